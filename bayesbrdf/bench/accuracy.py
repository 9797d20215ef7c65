"""The accuracy benchmark (DESIGN §9): what each knob's accuracy costs in wall time.

On synthetic data with known truth, each knob is swept while the others stay at their
defaults, and every setting is fitted (:func:`bayesbrdf.fitting.fit_table`) once per seed:

- ``phi_d`` (default ``tabulated``, the α-tabulated exact mean): quadrature ``K=1``, ``K=2``,
  ``K=4``, ``K=8``, ``K=16``; ``tabulated``; ``all-bins``.
- ``spectral`` (default ``effective``): ``effective``; ``centroids`` (one wavelength per
  channel, at the band weights' centroids instead of the default Stiles & Burch primaries);
  ``quadrature:2``, ``quadrature:3``, ``quadrature:4`` (per-channel Gauss nodes of the channel
  weights, :func:`bayesbrdf.physics.spectral.quadrature_rule`); ``bands:9``, ``bands:41``,
  ``bands:81``. Any ``quadrature:N`` or ``bands:N`` of
  :func:`~bayesbrdf.physics.model.parse_spectral` is accepted as a value.
- ``data`` (default ``reduced``, the φd-reduced grid): ``raw:0.5%``, ``raw:1%``, ``raw:2%``,
  ``raw:5%`` (raw-bin subsamples, ``FitOptions(scene="raw")``: σ0-only noise model, no
  dominance prior).
- ``mcmc`` (default ``32xS``): ``WxS``, W walkers per ensemble (26, 32, 64, 128) at the fixed
  S = ``max_steps``.

The data are the preset's parameters under the *exact* model (:mod:`bayesbrdf.bench.exact`:
every φd bin, the diffraction lobe over a 1 nm spectrum), with the preset's noise; seed i adds
i to the preset's noise seed and fits with seed i. So every approximation of the fitted model
— φd quadrature, effective wavelengths, bands — is a real model error here, as it is on
measured data.

Per setting (averaged over the seeds):

- ``wall_s``: wall time of the fit (reduction, derivative test, plan, MAP, sampling, run);
  ``cpu_s`` the CPU time of all threads of the process meanwhile, ``map_s`` the MAP search.
- ``pred_error``: relative RMS error in log space of the setting's prediction at the truth
  against the exact prediction, ``sqrt(mean((log(ρ + ε) − log(ρ_exact + ε))²))`` over the
  observations the fit sees (valid cells and channels, or raw bins).
- ``pred_error_knob``: the error this knob's setting adds, against the prediction that
  differs from it in this knob only: for ``phi_d``, the all-bins mean in the default
  (effective) spectral mode; for ``spectral``, the exact model (so it equals ``pred_error``);
  0 for ``data`` and ``mcmc``, whose settings change the information and the sampler, not the
  model. The fronts judge prediction error by this column, since the spectral error of the
  default mode is in every other knob's ``pred_error``.
- ``post_error``: max over the physical parameters of ``|mean − truth| / sd``; ``covered``:
  share of them inside the 94 % HDI.

Every fit uses the same fixed budget (:class:`Budget`): E ensembles of W walkers for exactly
``max_steps`` steps (the convergence rule is switched off with ``min_ess = inf``, so no fit
stops early), and the MAP search of ``fit --quick``. The default configuration is fitted once
per seed and appears in every knob's front. A default is *on the front* of its knob when no
setting of that knob is both faster and more accurate (:func:`fronts`, per error measure).

A knob may name its values: ``knobs=["spectral=effective,quadrature:3,bands:81"]`` (on the
command line ``--knob spectral=effective,quadrature:3,bands:81``) sweeps exactly those (and
the default), in either mode.

Quick mode (:data:`QUICK_VALUES`, :data:`QUICK_BUDGET`) sweeps two values per knob with one
seed, a tiny MCMC budget (10 steps) and a short MAP search that is also offered the truth as
a start: it checks that the benchmark runs and produces every column (in the test suite); its
errors are not those of converged posteriors.
"""

import math
import os
import platform
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from bayesbrdf.core.atomic import output_folder, write_rows_csv
from bayesbrdf.core.errors import BadInput

__all__ = [
    "COLUMNS",
    "DEFAULTS",
    "FULL_BUDGET",
    "FULL_VALUES",
    "KNOBS",
    "PRESET",
    "QUICK_BUDGET",
    "QUICK_VALUES",
    "Budget",
    "Setting",
    "bench_accuracy",
    "fronts",
    "parse_setting",
    "posterior_error",
    "write_csv",
]

#: The synthetic preset whose parameters generate the data.
PRESET = "metal-diffraction"
KNOBS = ("phi_d", "spectral", "data", "mcmc")
#: CSV columns, in order (the first six are DESIGN §9's).
COLUMNS = (
    "knob",
    "value",
    "wall_s",
    "pred_error",
    "post_error",
    "covered",
    "pred_error_knob",
    "cpu_s",
    "map_s",
    "seeds",
    "default",
)


@dataclass(frozen=True)
class Budget:
    """The fixed fit budget of every setting (the ``mcmc`` knob changes ``walkers``).

    Attributes
    ----------
    ensembles, walkers, max_steps : int
        Ensembles, walkers per ensemble, steps per walker (exactly; no early stop).
    n_candidates, n_map_starts : int
        MAP search (prior draws screened, local optimisations).
    seeds : int
        Seeds per setting.
    truth_start : bool
        Add the truth to the MAP candidates (quick mode only: a shorter search; the truth
        is then not a fair test of the search).
    """

    ensembles: int = 2
    walkers: int = 32
    max_steps: int = 200
    n_candidates: int = 300
    n_map_starts: int = 2
    seeds: int = 3
    truth_start: bool = False


#: The full benchmark's budget: ``fit --quick``'s MAP search and ensembles, fit's default walkers.
FULL_BUDGET = Budget()
#: Quick mode: one seed, 2P + 2 = 26 walkers, 10 steps, a short MAP search started at the truth.
QUICK_BUDGET = Budget(
    walkers=26, max_steps=10, n_candidates=30, n_map_starts=1, seeds=1, truth_start=True
)

#: Values of each knob in the full sweep (``mcmc``: walkers per ensemble).
FULL_VALUES: dict[str, tuple[str, ...]] = {
    "phi_d": ("K=1", "K=2", "K=4", "K=8", "K=16", "tabulated", "all-bins"),
    "spectral": (
        "effective",
        "centroids",
        "quadrature:2",
        "quadrature:3",
        "quadrature:4",
        "bands:9",
        "bands:41",
        "bands:81",
    ),
    "data": ("reduced", "raw:0.5%", "raw:1%", "raw:2%", "raw:5%"),
    "mcmc": ("26", "32", "64", "128"),
}
#: Values of each knob in quick mode (``mcmc`` "26" is the quick budget's default).
QUICK_VALUES: dict[str, tuple[str, ...]] = {
    "phi_d": ("tabulated", "K=4"),
    "spectral": ("effective", "bands:9"),
    "data": ("reduced", "raw:0.5%"),
    "mcmc": ("26", "52"),
}
#: Default value of each knob (``mcmc``: the budget's walkers, filled in per run).
DEFAULTS = {"phi_d": "tabulated", "spectral": "effective", "data": "reduced", "mcmc": None}


@dataclass(frozen=True)
class Setting:
    """One knob setting, the others at default.

    Attributes
    ----------
    knob, value : str
        The knob and its value's label (``mcmc`` values are labelled ``WxS`` in the rows).
    phi_mode : str
        ``tabulated``, ``quadrature`` or ``all-bins``.
    K : int
        Quadrature points.
    spectral : str
        ``effective``, ``quadrature:N`` or ``bands:N``.
    centroids : bool
        Effective wavelengths at the band weights' centroids instead of the default ones.
    raw_fraction : float or None
        Share of raw bins (None: the reduced grid).
    walkers : int or None
        Walkers per ensemble (None: the budget's).
    """

    knob: str
    value: str
    phi_mode: str = "tabulated"
    K: int = 4
    spectral: str = "effective"
    centroids: bool = False
    raw_fraction: float | None = None
    walkers: int | None = None

    def config(self, budget: Budget) -> tuple:
        """What is fitted (settings with equal configs are fitted once)."""
        return (
            self.phi_mode,
            self.K if self.phi_mode == "quadrature" else 0,
            self.spectral,
            self.centroids,
            self.raw_fraction,
            self.walkers or budget.walkers,
        )

    def relative_cost(self, budget: Budget) -> float:
        """A rough relative cost, to run cheap settings first."""
        cost = {"tabulated": 1.0, "all-bins": 10.0}.get(self.phi_mode, 1.0 + self.K / 16)
        if self.spectral.startswith("bands:"):
            cost *= 1.0 + int(self.spectral.split(":")[1]) / 9
        elif self.spectral.startswith("quadrature:"):  # 3N terms against effective's 3
            cost *= 1.0 + (int(self.spectral.split(":")[1]) - 1) / 4
        if self.raw_fraction is not None:
            cost *= 0.5 + self.raw_fraction * 10
        return cost * (self.walkers or budget.walkers) / budget.walkers


def parse_setting(knob: str, value: str) -> Setting:
    """The :class:`Setting` of a knob value label (BadInput for an unknown one)."""
    if knob == "phi_d":
        if value in ("tabulated", "all-bins"):
            return Setting(knob, value, phi_mode=value)
        if value.startswith("K="):
            k = _positive_int(value[2:], f"phi_d value {value!r}")
            return Setting(knob, value, phi_mode="quadrature", K=k)
    elif knob == "spectral":
        if value == "effective":
            return Setting(knob, value)
        if value == "centroids":
            return Setting(knob, value, centroids=True)
        if value.startswith(("bands:", "quadrature:")):
            from bayesbrdf.physics.model import parse_spectral

            parse_spectral(value)  # BadInput for an unknown N
            return Setting(knob, value, spectral=value)
    elif knob == "data":
        if value == "reduced":
            return Setting(knob, value)
        if value.startswith("raw:") and value.endswith("%"):
            try:
                pct = float(value[4:-1])
            except ValueError:
                pct = math.nan
            if 0.0 < pct <= 100.0:
                return Setting(knob, value, raw_fraction=pct / 100.0)
    elif knob == "mcmc":
        return Setting(knob, value, walkers=_positive_int(value, f"mcmc value {value!r}"))
    else:
        raise BadInput(f"unknown knob {knob!r}; knobs: {', '.join(KNOBS)}")
    raise BadInput(f"unknown value {value!r} of knob {knob}")


def _positive_int(text: str, what: str) -> int:
    try:
        n = int(text)
    except ValueError:
        n = 0
    if n < 1:
        raise BadInput(f"{what}: expected a positive integer")
    return n


def posterior_error(
    summary: Mapping[str, Mapping[str, float]], truth: Mapping[str, float]
) -> tuple[float, float]:
    """``post_error`` and ``covered`` of one posterior summary (DESIGN §9).

    Parameters
    ----------
    summary : mapping
        name -> ``{mean, sd, hdi_low, hdi_high}`` (:func:`bayesbrdf.inference.results.summarize`).
    truth : mapping
        The true physical parameters; only these names are scored.

    Returns
    -------
    post_error : float
        Max over the parameters of ``|mean − truth| / sd`` (inf where sd = 0 and mean ≠ truth).
    covered : float
        Share of the parameters with the truth inside ``[hdi_low, hdi_high]``.
    """
    z, inside = [], []
    for name, value in truth.items():
        s = summary[name]
        err = abs(s["mean"] - value)
        z.append(err / s["sd"] if s["sd"] > 0 else (0.0 if err == 0 else math.inf))
        inside.append(s["hdi_low"] <= value <= s["hdi_high"])
    return float(max(z)), float(np.mean(inside))


def _spec(setting: Setting, base):
    """The fitted model of a setting (the preset's model with this spectral treatment)."""
    from bayesbrdf.physics.spectral import band_centroids

    spec = replace(base, spectral=setting.spectral)
    if setting.centroids:
        spec = replace(spec, wavelengths=tuple(float(w) for w in band_centroids(81)))
    spec.validate()
    return spec


def _options(setting: Setting, budget: Budget, seed: int):
    from bayesbrdf.fitting import FitOptions

    return FitOptions(
        walkers=setting.walkers or budget.walkers,
        ensembles=budget.ensembles,
        max_steps=budget.max_steps,
        chunk=budget.max_steps,
        seed=seed,
        n_candidates=budget.n_candidates,
        n_map_starts=budget.n_map_starts,
        min_ess=math.inf,
        phi_mode=setting.phi_mode,
        phi_samples=setting.K,
        scene="reduced" if setting.raw_fraction is None else "raw",
        raw_fraction=setting.raw_fraction or 0.01,
    )


def _prediction_errors(setting, spec, out, table, grid, truth, options) -> tuple[float, float]:
    """(pred_error, error against the all-bins φd mean) at the truth, over the fit's observations.

    The second is what the ``phi_d`` front uses; it is NaN where no ``phi_d`` setting can share
    the configuration (raw bins, other spectral modes) and 0 for ``all-bins`` itself.
    """
    from bayesbrdf.bench.exact import prediction_error, raw_reference, reduced_reference
    from bayesbrdf.evaluation.plan import RawScene, ReducedScene, compile_plan
    from bayesbrdf.posterior.log_posterior import FitData
    from bayesbrdf.reduction import subsample_raw

    reduced = out.reduced
    theta = np.array([[truth[n] for n in spec.parameter_names]])
    if setting.raw_fraction is not None:
        # The fit's own subsample and mask (fit._raw_scene: same seed, same θd cut).
        sample = subsample_raw(table, setting.raw_fraction, seed=options.seed)
        raw_scene = RawScene(sample)
        cut = np.radians(reduced.settings["theta_d_cut_deg"])
        mask = raw_scene.channel_mask & (raw_scene.theta_d < cut)[:, None]
        pred = compile_plan(spec, raw_scene, eps=reduced.eps).evaluate(theta)[0]
        return prediction_error(pred, raw_reference(grid, sample), mask, eps=reduced.eps), np.nan
    scene = ReducedScene(reduced, phi_mode=setting.phi_mode, K=setting.K)
    mask = FitData.from_scene(reduced, scene).mask
    pred = compile_plan(spec, scene, eps=reduced.eps).evaluate(theta)[0]
    cells = scene.cells
    ref = reduced_reference(grid, reduced)[cells[:, 0], cells[:, 1]]
    err = prediction_error(pred, ref, mask, eps=reduced.eps)
    if setting.phi_mode == "all-bins":
        return err, 0.0
    if setting.spectral != DEFAULTS["spectral"] or setting.centroids:
        return err, np.nan
    exact = ReducedScene(reduced, phi_mode="all-bins")
    ref_phi = compile_plan(spec, exact, eps=reduced.eps).evaluate(theta)[0]
    return err, prediction_error(pred, ref_phi, mask, eps=reduced.eps)


def _knob_error(knob: str, result: Mapping) -> float:
    """The ``pred_error_knob`` of one fit: the prediction error this knob's setting adds."""
    if knob == "phi_d":
        return result["pred_error_phi"]
    if knob == "spectral":
        return result["pred_error"]
    return 0.0  # data and mcmc settings do not change the model


def _fit_one(setting, base_spec, budget, seed, table, grid, truth) -> dict:
    """Fit one setting to one seed's table; its errors and times."""
    from bayesbrdf.fitting import fit_table
    from bayesbrdf.inference.results import summarize

    spec = _spec(setting, base_spec)
    options = _options(setting, budget, seed)
    starts = [dict(truth, sigma0=0.01)] if budget.truth_start else ()
    c0 = time.process_time()
    out = fit_table(table, spec, options, starts=starts)
    cpu = time.process_time() - c0
    summary = summarize(out.run, names=list(truth))
    post_error, covered = posterior_error(summary, truth)
    worst = max(
        truth, key=lambda n: abs(summary[n]["mean"] - truth[n]) / max(summary[n]["sd"], 1e-300)
    )
    pred_error, pred_phi = _prediction_errors(setting, spec, out, table, grid, truth, options)
    return {
        "wall_s": out.wall_s,
        "cpu_s": cpu,
        "map_s": out.map_s,
        "pred_error": pred_error,
        "pred_error_phi": pred_phi,
        "post_error": post_error,
        "covered": covered,
        "worst": worst,
    }


def _row(setting: Setting, results: Sequence[dict], budget: Budget, default: bool) -> dict:
    row: dict[str, Any] = {"knob": setting.knob, "value": _label(setting, budget)}
    for key in ("wall_s", "pred_error", "post_error", "covered"):
        row[key] = float(np.mean([r[key] for r in results]))
    row["pred_error_knob"] = float(np.mean([_knob_error(setting.knob, r) for r in results]))
    row["cpu_s"] = float(np.mean([r["cpu_s"] for r in results]))
    row["map_s"] = float(np.mean([r["map_s"] for r in results]))
    row["seeds"] = len(results)
    row["default"] = bool(default)
    return {k: row[k] for k in COLUMNS}


def _label(setting: Setting, budget: Budget) -> str:
    if setting.knob == "mcmc":
        return f"{setting.walkers or budget.walkers}x{budget.max_steps}"
    return setting.value


def _defaults(budget: Budget) -> dict[str, str]:
    """Default value label of every knob."""
    return {k: (v if v is not None else f"{budget.walkers}x{budget.max_steps}")
            for k, v in DEFAULTS.items()}  # fmt: skip


def fronts(
    rows: Sequence[Mapping], defaults: Mapping[str, str], *, time_key: str = "wall_s"
) -> dict:
    """Whether each knob's default is on its Pareto front (DESIGN §9), per error measure.

    A setting dominates the default when it is faster (``time_key``: ``wall_s``, or ``cpu_s``,
    which a loaded machine disturbs less) and strictly more accurate: a lower prediction error
    of its own (``pred_error_knob``, the key ``pred_error`` of ``dominated_by``) or
    ``post_error``, or a higher ``covered``.

    Returns
    -------
    dict
        knob -> ``{"default", "on_front" (all three measures), "dominated_by"}`` with
        ``dominated_by`` -> measure -> list of values.
    """
    out = {}
    for knob, dval in defaults.items():
        sel = [r for r in rows if r["knob"] == knob]
        d = next((r for r in sel if r["value"] == dval), None)
        if d is None:
            continue
        dominated = {}
        for key, column, sign in (
            ("pred_error", "pred_error_knob", 1.0),
            ("post_error", "post_error", 1.0),
            ("covered", "covered", -1.0),
        ):
            dominated[key] = [
                r["value"]
                for r in sel
                if r is not d
                and float(r[time_key]) < float(d[time_key])
                and sign * float(r[column]) < sign * float(d[column])
                and np.isfinite(float(r[column]))
            ]
        out[knob] = {
            "default": dval,
            "on_front": not any(dominated.values()),
            "dominated_by": dominated,
        }
    return out


def _split_knobs(entries: Sequence[str]) -> tuple[tuple[str, ...], dict[str, tuple[str, ...]]]:
    """Knob names and the values named by ``knob=v1,v2`` entries (BadInput for unknown knobs)."""
    knobs: list[str] = []
    named: dict[str, tuple[str, ...]] = {}
    for entry in entries:
        knob, sep, rest = str(entry).partition("=")
        knob = knob.strip()
        if knob not in KNOBS:
            raise BadInput(f"unknown knob {knob!r}; knobs: {', '.join(KNOBS)}")
        if sep:
            vals = tuple(v.strip() for v in rest.split(",") if v.strip())
            if not vals:
                raise BadInput(f"--knob {entry!r}: no values after '='; e.g. {knob}=a,b")
            named[knob] = tuple(dict.fromkeys(named.get(knob, ()) + vals))
        if knob not in knobs:
            knobs.append(knob)
    return tuple(knobs), named


def _settings(values: Mapping[str, Sequence[str]], knobs: Sequence[str]) -> list[Setting]:
    return [parse_setting(k, v) for k in knobs for v in values[k]]


def bench_accuracy(
    *,
    quick: bool = False,
    budget: Budget | None = None,
    knobs: Sequence[str] | None = None,
    values: Mapping[str, Sequence[str]] | None = None,
    first_seed: int = 0,
    out: str | os.PathLike | None = None,
    log: Callable[[str], None] | None = None,
    command: str | None = None,
) -> dict:
    """Run the accuracy benchmark (module docstring).

    Parameters
    ----------
    quick : bool
        The quick sweep and budget (:data:`QUICK_VALUES`, :data:`QUICK_BUDGET`).
    budget : Budget, optional
        Overrides the mode's budget.
    knobs : sequence of str, optional
        Sweep only these knobs (default all of :data:`KNOBS`). An entry ``"knob=v1,v2,..."``
        also names the knob's values (as ``values`` does).
    values : mapping, optional
        Knob -> value labels, overriding the mode's values (the default value is added).
    first_seed : int
        Seeds are ``first_seed, first_seed + 1, ...``.
    out : path, optional
        Folder for ``accuracy_vs_time.csv`` (rewritten atomically after each setting, so a
        long run shows its progress) and ``accuracy_vs_time.png``.
    log : callable, optional
        Receives one progress line per fit.
    command : str, optional
        The command line, recorded in the CSV header.

    Returns
    -------
    dict
        ``rows`` (dicts with :data:`COLUMNS`), ``fronts`` (:func:`fronts` on wall time),
        ``fronts_cpu`` (on CPU time), ``defaults``,
        ``config`` (data, model, budget, machine), ``files``.
    """
    from bayesbrdf.bench.exact import exact_grid, exact_table
    from bayesbrdf.io.synthetic import PRESETS

    budget = budget or (QUICK_BUDGET if quick else FULL_BUDGET)
    if min(budget.ensembles - 1, budget.walkers, budget.max_steps, budget.seeds) < 1:
        raise BadInput("the budget needs >= 2 ensembles, and walkers, steps and seeds >= 1")
    knobs, named = _split_knobs(knobs or KNOBS)
    values = dict(QUICK_VALUES if quick else FULL_VALUES) | named | dict(values or {})
    defaults = _defaults(budget)
    for k in knobs:  # the default is part of every front
        dv = str(budget.walkers) if k == "mcmc" else defaults[k]
        if dv not in values[k]:
            values[k] = (dv, *values[k])
    settings = _settings(values, knobs)
    out_dir = output_folder(out)

    preset = PRESETS[PRESET]
    base_spec = preset.spec
    truth = {n: float(preset.parameters[n]) for n in base_spec.parameter_names}
    grid = exact_grid(base_spec, truth)
    seeds = [first_seed + i for i in range(budget.seeds)]
    tables = {}
    config = _config(preset, budget, seeds, knobs, command)

    # Fit each distinct configuration once per seed, cheapest first.
    unique: dict[tuple, Setting] = {}
    for s in sorted(settings, key=lambda s: s.relative_cost(budget)):
        unique.setdefault(s.config(budget), s)
    results: dict[tuple, list[dict]] = {}
    rows: list[dict] = []
    for n, (key, setting) in enumerate(unique.items(), start=1):
        results[key] = []
        for seed in seeds:
            if seed not in tables:
                tables[seed] = exact_table(
                    base_spec, preset.truth(), noise=preset.noise, seed=preset.seed + seed,
                    grid=grid,
                )  # fmt: skip
            r = _fit_one(setting, base_spec, budget, seed, tables[seed], grid, truth)
            results[key].append(r)
            if log is not None:
                log(
                    f"[{n}/{len(unique)}] {setting.knob}={_label(setting, budget)} seed {seed}: "
                    f"wall {r['wall_s']:.1f} s, pred_error {r['pred_error']:.2e}, "
                    f"post_error {r['post_error']:.2f} ({r['worst']}), covered {r['covered']:.2f}"
                )
        rows = [
            _row(s, results[s.config(budget)], budget, _label(s, budget) == defaults[s.knob])
            for s in settings
            if s.config(budget) in results and len(results[s.config(budget)]) == len(seeds)
        ]
        if out_dir is not None:
            write_csv(out_dir / "accuracy_vs_time.csv", rows, config)
    files = {}
    if out_dir is not None:
        from bayesbrdf.plots import plot_accuracy_fronts, save_figure

        files["csv"] = str(out_dir / "accuracy_vs_time.csv")
        files["png"] = str(out_dir / "accuracy_vs_time.png")
        save_figure(plot_accuracy_fronts(rows, defaults=defaults), files["png"], dpi=100)
    return {
        "rows": rows,
        "fronts": fronts(rows, {k: defaults[k] for k in knobs}),
        "fronts_cpu": fronts(rows, {k: defaults[k] for k in knobs}, time_key="cpu_s"),
        "defaults": {k: defaults[k] for k in knobs},
        "config": config,
        "files": files,
    }


def _config(preset, budget: Budget, seeds, knobs, command) -> dict:
    from bayesbrdf.bench.exact import FINE_CAMERA
    from bayesbrdf.evaluation.plan import get_num_threads

    return {
        "command": command,
        "data": {
            "preset": preset.name,
            "parameters": dict(preset.parameters),
            "noise": preset.noise,
            "noise_seeds": [preset.seed + s for s in seeds],
            "exact_model": f"every phi_d bin; diffraction over a 1 nm spectrum ({FINE_CAMERA} "
            "x D65, 380-780 nm)",
        },
        "model": {"name": preset.model, "fresnel": preset.fresnel, "masking": preset.masking},
        "budget": {
            "ensembles": budget.ensembles,
            "walkers": budget.walkers,
            "max_steps": budget.max_steps,
            "early_stop": False,
            "n_candidates": budget.n_candidates,
            "n_map_starts": budget.n_map_starts,
            "seeds": seeds,
            "dominance_prior_weight": 1.0,
        },
        "knobs": list(knobs),
        "machine": {
            "cpu_count": os.cpu_count(),
            "threads": get_num_threads(),
            "load_average_at_start": os.getloadavg()[0],
            "processor": platform.processor() or platform.machine(),
        },
        "started": time.strftime("%Y-%m-%d %H:%M:%S %Z"),
    }


def write_csv(path: str | os.PathLike, rows: Sequence[Mapping], config: Mapping) -> Path:
    """Write the rows as CSV (atomically), with the configuration as ``#`` header comments.

    Read it back with ``csv.DictReader(line for line in f if not line.startswith("#"))`` or
    ``pandas.read_csv(path, comment="#")``.
    """
    path = Path(path)
    d, b, m = config["data"], config["budget"], config["machine"]
    header = [
        "bayesbrdf bench accuracy (DESIGN §9): one row per knob setting, the others at default",
        f"command: {config.get('command') or 'bayesbrdf bench accuracy'}",
        f"data: synthetic:{d['preset']} parameters under the exact model ({d['exact_model']}), "
        f"log-normal noise {d['noise']}, noise seeds {d['noise_seeds']}",
        f"model: {config['model']['name']}, fresnel {config['model']['fresnel']}, "
        f"{config['model']['masking']} Smith",
        f"budget per fit: {b['ensembles']} ensembles x walkers x {b['max_steps']} steps (no "
        f"early stop), MAP from {b['n_candidates']} prior draws / {b['n_map_starts']} starts, "
        f"dominance prior beta = 1 on the reduced grid; fit seeds {b['seeds']}",
        f"machine: {m['cpu_count']} CPUs, {m['threads']} plan threads, load average "
        f"{m['load_average_at_start']:.2f} at start ({config['started']}), no accelerator",
        "wall_s/cpu_s/map_s: fit wall time / CPU time of all threads / MAP search, seconds; "
        "pred_error: RMS of log(rho+eps) - log(rho_exact+eps) at the truth over the fit's "
        "observations; pred_error_knob: the error this knob adds (phi_d: vs the all-bins mean; "
        "spectral: = pred_error; data, mcmc: 0, they do not change the model); "
        "post_error: max |mean - truth|/sd over physical parameters; covered: share in the "
        "94 % HDI; means over seeds",
    ]
    out = ({k: _fmt(r[k]) for k in COLUMNS} for r in rows)
    return write_rows_csv(path, COLUMNS, out, comments=header)


def _fmt(v):
    if isinstance(v, bool):
        return int(v)
    if isinstance(v, float):
        return f"{v:.6g}"
    return v
