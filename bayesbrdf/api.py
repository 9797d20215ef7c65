"""The public API: one call per pipeline stage, on a source name or a table.

``import bayesbrdf as bb`` exposes these names lazily (:mod:`bayesbrdf` resolves them on first
use), so importing the package costs numpy only. Each function is a thin, documented entry to
the stage that does the work; the stages' own modules stay available for finer control.

Examples
--------
>>> import bayesbrdf as bb
>>> table = bb.open_source("synthetic:metal-no-diffraction")
>>> table.values.shape
(90, 90, 180, 3)
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import numpy as np

from bayesbrdf.core.table import BRDFTable
from bayesbrdf.physics.model import ModelSpec

if TYPE_CHECKING:
    import xarray

    from bayesbrdf.dettest.derivatives import DetTest
    from bayesbrdf.evaluation.render import Rendering
    from bayesbrdf.fitting import FitOptions
    from bayesbrdf.wavelength import WavelengthResult

__all__ = [
    "Run",
    "RunPrediction",
    "derivative_test",
    "evaluate",
    "even_draws",
    "fit",
    "open_source",
    "read_run",
    "render_spheres",
    "run_prediction",
    "summarize",
    "wavelength_test",
]

Source = str | os.PathLike | BRDFTable


def open_source(source: str | os.PathLike, **options: Any) -> BRDFTable:
    """Open a measured, reconstructed or synthetic BRDF as a table on the MERL grid.

    Parameters
    ----------
    source : str or os.PathLike
        ``nbrdf:NAME`` (a neural reconstruction of a MERL material, from the data home),
        ``synthetic:PRESET`` (a material with known parameters) or the path of a MERL
        ``.binary`` file.
    **options
        Passed to :func:`bayesbrdf.io.sources.open_source`: ``nbrdf_weights``,
        ``synthetic_noise``, ``synthetic_seed``, ``allow_nonfinite``, ``convention``.

    Returns
    -------
    BRDFTable
        Values (90, 90, 180, 3) in 1/sr with their validity mask and provenance.

    Raises
    ------
    BadInput
        For an unknown source, a malformed file or missing reference data.

    See Also
    --------
    bayesbrdf.get_data_home : Where ``nbrdf:`` sources are found.

    References
    ----------
    .. [1] W. Matusik, H. Pfister, M. Brand and L. McMillan, "A data-driven reflectance
       model", ACM TOG 22(3), 2003 (the MERL database and its half-angle grid).
    .. [2] A. Sztrajman, G. Rainer, T. Ritschel and T. Weyrich, "Neural BRDF representation
       and importance sampling", Computer Graphics Forum 40(6), 2021 (the reconstructions).

    Examples
    --------
    >>> import bayesbrdf as bb
    >>> bb.open_source("synthetic:metal-no-diffraction").provenance["kind"]
    'synthetic'
    """
    from bayesbrdf.io.sources import open_source as _open

    return _open(os.fspath(source), **options)


def _table(source: Source) -> BRDFTable:
    return source if isinstance(source, BRDFTable) else open_source(source)


def _spec(model: str | ModelSpec, **model_options: Any) -> ModelSpec:
    if isinstance(model, ModelSpec):
        return replace(model, **model_options) if model_options else model
    return ModelSpec.parse(model, **model_options)


def _settings(
    model: str | ModelSpec, options: FitOptions | None, quick: bool, kwargs: dict[str, Any]
) -> tuple[ModelSpec, FitOptions]:
    """The spec and the fit options that :func:`fit` and :func:`wavelength_test` are given."""
    from bayesbrdf.fitting import FitOptions, with_quick

    fit_opts, model_opts = _split_options(kwargs)
    opts = options if options is not None else FitOptions()
    if quick:
        opts = with_quick(opts)
    return _spec(model, **model_opts), replace(opts, **fit_opts)


def _split_options(options: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    """Split keyword options into FitOptions fields and ModelSpec fields (unknown: error)."""
    from bayesbrdf.core.errors import BadInput
    from bayesbrdf.fitting import FitOptions

    fit_names = {f.name for f in fields(FitOptions)}
    model_names = {f.name for f in fields(ModelSpec)} - {"effects", "extra"}
    unknown = sorted(set(options) - fit_names - model_names)
    if unknown:
        raise BadInput(
            f"unknown option(s) {', '.join(unknown)}; fit options: {', '.join(sorted(fit_names))}"
            f"; model options: {', '.join(sorted(model_names))}"
        )
    fit_opts = {k: v for k, v in options.items() if k in fit_names}
    model_opts = {k: v for k, v in options.items() if k in model_names}
    return fit_opts, model_opts


class Run:
    """A posterior run: the arviz DataTree, its summary and its provenance.

    Parameters
    ----------
    tree : xarray.DataTree
        The run as :func:`bayesbrdf.inference.results.build_run` makes it (groups
        ``posterior``, ``sample_stats``, ``observed_data``, ``constant_data``,
        ``log_likelihood``; see the arviz page of the docs).

    Attributes
    ----------
    tree : xarray.DataTree
        Hand it to arviz-stats and arviz-plots as it is.

    See Also
    --------
    fit : Makes a run.
    read_run : Reads one from a NetCDF file.

    Examples
    --------
    >>> import bayesbrdf as bb
    >>> run = bb.fit("synthetic:metal-no-diffraction", "lambert+ggx", quick=True)  # doctest: +SKIP
    >>> run.converged, run.summary["parameters"]["alpha"]["mean"]  # doctest: +SKIP
    (False, 0.08...)
    """

    def __init__(self, tree: xarray.DataTree) -> None:
        self.tree = tree
        self._summary: dict | None = None

    @property
    def provenance(self) -> dict[str, Any]:
        """Source, model, sampler settings, convergence diagnostics, versions and timings."""
        from bayesbrdf.inference.results import run_info

        return run_info(self.tree)

    @property
    def summary(self) -> dict[str, Any]:
        """The run summary (DESIGN §8): parameters, convergence, LOO, micro-geometry."""
        if self._summary is None:
            from bayesbrdf.fitting import run_summary

            self._summary = run_summary(self.tree)
        return self._summary

    @property
    def converged(self) -> bool:
        """Whether every parameter passed the convergence rule (nested R-hat and ESS)."""
        return bool(self.summary["converged"])

    @property
    def posterior(self) -> xarray.Dataset:
        """The posterior draws, dims (chain, draw) with chain = walker (coordinate ensemble)."""
        return self.tree["posterior"].to_dataset()

    def to_netcdf(self, path: str | os.PathLike) -> Path:
        """Write the run atomically to a NetCDF file; return its path."""
        from bayesbrdf.inference.results import write_run

        return write_run(Path(path), self.tree)

    def __repr__(self) -> str:
        s = self.summary
        loo = s.get("loo") or {}
        lines = [
            f"<bayesbrdf.Run {s.get('source')}: {s['model']['model']}>",
            f"converged {s['converged']}  steps {s['n_steps']}  "
            f"{s['n_walkers']} walkers x {s['n_ensembles']} ensembles",
            f"LOO elpd {loo.get('elpd', float('nan')):.1f}  "
            f"{'reliable' if loo.get('reliable') else 'UNRELIABLE (Pareto k)'}",
            f"{'parameter':<16}{'mean':>12}{'sd':>12}{'hdi 3%':>12}{'hdi 97%':>12}{'r_hat':>8}",
        ]
        for name, p in s["parameters"].items():
            row = [p[k] for k in ("mean", "sd", "hdi_low", "hdi_high")]
            lines.append(
                f"{name:<16}" + "".join(f"{v:>12.5g}" for v in row) + f"{p['r_hat']:>8.3f}"
            )
        if not s["converged"]:
            lines.append("not converged: do not read these numbers as a posterior")
        return "\n".join(lines)


def fit(
    source: Source,
    model: str | ModelSpec = "lambert+ggx+diffraction",
    *,
    options: FitOptions | None = None,
    quick: bool = False,
    progress: Callable[[str], None] | None = None,
    **kwargs: Any,
) -> Run:
    """Sample the posterior of a model of one material.

    Parameters
    ----------
    source : str, os.PathLike or BRDFTable
        A source for :func:`open_source`, or a table it returned.
    model : str or ModelSpec
        Effects joined by ``+`` (e.g. ``"lambert+ggx+diffraction"``; see
        :class:`ModelSpec` for every effect), or a spec.
    options : FitOptions, optional
        Sampler settings; default ``FitOptions()``.
    quick : bool
        Start from the quick settings (:data:`bayesbrdf.fitting.QUICK`): a short but real
        run, for tests and demos; convergence is still reported honestly.
    progress : callable, optional
        Told each stage as it starts and ends (loading, derivative test, MAP, sampling, LOO),
        e.g. ``print``; None (default) is silent.
    **kwargs
        Any :class:`FitOptions` field (``seed``, ``max_steps``, ``moves``, ...) or
        :class:`ModelSpec` option (``fresnel``, ``masking``, ``spectral``, ...).

    Returns
    -------
    Run
        The posterior with its summary and provenance.

    Raises
    ------
    BadInput
        For an unknown option, model or source, or settings out of range.

    See Also
    --------
    read_run : Read a run written by :meth:`Run.to_netcdf` or ``bayesbrdf fit``.
    bayesbrdf.plots : Figures of a run.

    References
    ----------
    .. [1] N. Holzschuch and R. Pacanowski, "Identifying diffraction effects in measured
       reflectances", EGSR 2015.
    .. [2] D. Foreman-Mackey et al., "emcee: The MCMC Hammer", PASP 125, 2013.

    Examples
    --------
    >>> import bayesbrdf as bb
    >>> run = bb.fit("synthetic:metal-diffraction", quick=True, seed=1)  # doctest: +SKIP
    >>> print(run)  # doctest: +SKIP
    """
    from bayesbrdf.fitting import check_options, fit_table

    spec, opts = _settings(model, options, quick, kwargs)
    check_options(opts, spec)  # before the source is read
    return Run(fit_table(_table(source), spec, opts, progress=progress).run)


def read_run(path: str | os.PathLike) -> Run:
    """Read a run from a NetCDF file written by :meth:`Run.to_netcdf` or ``bayesbrdf fit``.

    Parameters
    ----------
    path : str or os.PathLike
        The file.

    Returns
    -------
    Run

    Raises
    ------
    BadInput
        When the file is missing or is not a bayesbrdf run.

    See Also
    --------
    fit, summarize

    Examples
    --------
    >>> import bayesbrdf as bb
    >>> run = bb.read_run("run.nc")  # doctest: +SKIP
    """
    from bayesbrdf.inference.results import read_run as _read

    return Run(_read(Path(path)))


def summarize(run: Run | xarray.DataTree, var_names: list[str] | None = None) -> dict:
    """Posterior mean, sd, 94 % HDI, ESS and R-hat (classic and nested) per parameter.

    Parameters
    ----------
    run : Run or xarray.DataTree
        The run.
    var_names : list of str, optional
        Parameters to summarise (default every scalar parameter).

    Returns
    -------
    dict
        ``{name: {"mean", "sd", "hdi_low", "hdi_high", "ess_bulk", "ess_tail", "r_hat",
        "nested_r_hat"}}``, the HDI at 94 %.

    See Also
    --------
    Run.summary : The whole summary, with convergence and LOO.

    References
    ----------
    .. [1] C. C. Margossian, M. D. Hoffman, P. Sountsov, L. Riou-Durand, A. Vehtari and
       A. Gelman, "Nested R-hat: assessing the convergence of Markov chain Monte Carlo when
       running many short chains", Bayesian Analysis, 2024.
    .. [2] A. Vehtari, A. Gelman, D. Simpson, B. Carpenter and P.-C. Bürkner, "Rank-normalization,
       folding, and localization: an improved R-hat", Bayesian Analysis 16(2), 2021.

    Examples
    --------
    >>> import bayesbrdf as bb
    >>> bb.summarize(bb.read_run("run.nc"))["alpha"]["mean"]  # doctest: +SKIP
    0.08...
    """
    from bayesbrdf.inference.results import summarize as _summarize

    return _summarize(cast("xarray.DataTree", getattr(run, "tree", run)), var_names)


def derivative_test(source: Source, **options: Any) -> DetTest:
    """The derivative test of Holzschuch & Pacanowski (2015) on one material, cell by cell.

    Parameters
    ----------
    source : str, os.PathLike or BRDFTable
        A source for :func:`open_source`, or a table.
    **options
        Passed to :func:`bayesbrdf.dettest.derivatives.compute_dettest`: ``threshold``,
        ``prior`` (``"ratio"`` or ``"threshold"``), ``min_discriminability``, ``tau``,
        ``pi_min``.

    Returns
    -------
    DetTest
        Per-cell statistic N, its noise, and the prior probability π of diffraction dominance
        that :func:`fit` uses.

    See Also
    --------
    bayesbrdf.plots.plot_dettest : The maps of N and π.

    References
    ----------
    .. [1] N. Holzschuch and R. Pacanowski, "Identifying diffraction effects in measured
       reflectances", EGSR 2015, §3.2 and §4.1.

    Examples
    --------
    >>> import bayesbrdf as bb
    >>> det = bb.derivative_test("synthetic:metal-diffraction")
    >>> det.to_json()["n_diffraction_cells"] > 0
    True
    """
    from bayesbrdf.dettest.derivatives import compute_dettest
    from bayesbrdf.reduction import reduce_table

    table = _table(source)
    options.setdefault("name", table.name)
    return compute_dettest(reduce_table(table), **options)


def wavelength_test(
    source: Source,
    model: str | ModelSpec = "lambert+ggx",
    *,
    options: FitOptions | None = None,
    quick: bool = False,
    progress: Callable[[str], None] | None = None,
    cv: str = "auto",
    k: int = 10,
    **kwargs: Any,
) -> WavelengthResult:
    """Is the wavelength dependence of S(f) consistent across R, G and B? (DESIGN §7).

    Fits three hypotheses that share ``model``'s specular lobe — H_λ (one PSD, scaled by
    wavelength), H_0 (no diffraction) and H_free (a PSD per channel) — compares them by
    cross-validation (PSIS-LOO, or blocked K-fold where PSIS is unreliable) and gives a
    verdict, ``inconclusive`` when the diagnostics do not allow one.

    Parameters
    ----------
    source : str, os.PathLike or BRDFTable
        A source for :func:`open_source`, or a table.
    model : str or ModelSpec
        The base model, without a diffraction effect (default ``"lambert+ggx"``).
    options : FitOptions, optional
        Sampler settings for the three fits.
    quick : bool
        Start from the quick settings (:data:`bayesbrdf.fitting.QUICK`).
    progress : callable, optional
        Told each fit's stages, prefixed with its hypothesis; None (default) is silent.
    cv : {"auto", "psis", "kfold"}
        How the hypotheses are cross-validated (:func:`bayesbrdf.wavelength.wavelength_test`):
        ``auto`` takes PSIS-LOO where every Pareto k is reliable, blocked K-fold otherwise.
    k : int
        Folds of K-fold (default 10).
    **kwargs
        :class:`FitOptions` fields or :class:`ModelSpec` options, as for :func:`fit`.

    Returns
    -------
    WavelengthResult
        The verdict and its reasons, the cross-validation comparison, the three fits'
        summaries, the residuals by region and figure 2(a)'s data.

    See Also
    --------
    fit, bayesbrdf.plots.plot_wavelength

    References
    ----------
    .. [1] A. Vehtari, A. Gelman and J. Gabry, "Practical Bayesian model evaluation using
       leave-one-out cross-validation and WAIC", Statistics and Computing 27, 2017.

    Examples
    --------
    >>> import bayesbrdf as bb
    >>> res = bb.wavelength_test("synthetic:metal-diffraction", quick=True)  # doctest: +SKIP
    >>> res.summary["verdict"]  # doctest: +SKIP
    """
    from bayesbrdf.fitting import check_options
    from bayesbrdf.wavelength import check_wavelength_options, hypothesis_specs
    from bayesbrdf.wavelength import wavelength_test as _test

    base, opts = _settings(model, options, quick, kwargs)
    check_wavelength_options(opts, cv=cv, k=k)  # before the source is read
    for spec in hypothesis_specs(base).values():
        check_options(opts, spec)
    return _test(_table(source), base, opts, progress=progress, cv=cv, k=k)


def evaluate(
    model: str | ModelSpec | None = None,
    parameters: dict[str, float] | None = None,
    theta_h: Any = None,
    theta_d: Any = None,
    phi_d: Any = None,
    *,
    run: Run | xarray.DataTree | str | os.PathLike | None = None,
    draws: int | None = None,
    noise: bool = True,
    **model_options: Any,
) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
    """A model's BRDF (1/sr, per channel) at half/difference angles (radians).

    Either a model with its parameters, or a fitted run (``run=``): the run's model at its
    posterior mean, or, with ``draws=N``, the posterior predictive mean and sd over N draws
    (:func:`run_prediction`).

    Parameters
    ----------
    model : str or ModelSpec, optional
        The model (not with ``run``).
    parameters : dict, optional
        Every parameter of the model by name (DESIGN §2.6; not with ``run``).
    theta_h, theta_d, phi_d : array_like
        Half and difference angles (Rusinkiewicz), broadcast together.
    run : Run, xarray.DataTree, str or os.PathLike, optional
        A fitted run, or the path of its NetCDF file, instead of ``model`` and ``parameters``.
    draws : int, optional
        With ``run``: the number of posterior draws (evenly spaced over the pooled draws) of
        the predictive mean and sd; None (default): the posterior-mean model only.
    noise : bool
        With ``draws``: include the fitted log-space noise floor σ0 in the predictive
        distribution (default; normal likelihood only), or give the mean and sd of the model
        itself over the draws (``False``).
    **model_options
        :class:`ModelSpec` options (``fresnel``, ``masking``, ...; not with ``run``).

    Returns
    -------
    numpy.ndarray or tuple of numpy.ndarray
        Shape ``broadcast_shape + (3,)``, finite and >= 0, 0 below the horizon; with
        ``draws``, the pair ``(mean, sd)`` of that shape.

    Raises
    ------
    BadInput
        For ``run`` with a model, parameters or model options; for a file that is not a run,
        a run of a model or run format this version cannot evaluate, ``draws`` < 1 or more
        than the run has, or a noise floor that the run's likelihood does not define.

    See Also
    --------
    bayesbrdf.physics.lobes.evaluate_components : The lobes one by one.
    run_prediction : The same for any evaluation of the run's model.

    References
    ----------
    .. [1] S. Rusinkiewicz, "A new change of variables for efficient BRDF representation",
       EGWR 1998 (the half/difference angles).
    .. [2] B. Walter, S. Marschner, H. Li and K. Torrance, "Microfacet models for refraction
       through rough surfaces", EGSR 2007 (GGX).

    Examples
    --------
    >>> import bayesbrdf as bb
    >>> rho = bb.evaluate("lambert", {"kd_R": 0.5, "kd_G": 0.5, "kd_B": 0.5}, 0.1, 0.2, 1.0)
    >>> bool(abs(rho[0] - 0.5 / 3.141592653589793) < 1e-12)
    True
    >>> angles = dict(theta_h=0.1, theta_d=0.2, phi_d=1.0)
    >>> mean, sd = bb.evaluate(run="run.nc", draws=64, **angles)  # doctest: +SKIP
    """
    from bayesbrdf.core.errors import BadInput
    from bayesbrdf.physics.lobes import evaluate as _evaluate

    if theta_h is None or theta_d is None or phi_d is None:
        raise BadInput("evaluate needs theta_h, theta_d and phi_d (radians)")
    if run is None:
        if draws is not None:
            raise BadInput("draws= needs run=: a model with given parameters has no posterior")
        if model is None or parameters is None:
            raise BadInput("evaluate needs a model and its parameters, or run=RUN")
        return _evaluate(_spec(model, **model_options), parameters, theta_h, theta_d, phi_d)
    if model is not None or parameters is not None or model_options:
        given = [n for n, v in (("model", model), ("parameters", parameters)) if v is not None]
        raise BadInput(
            f"run= fixes the model and its parameters; do not also give "
            f"{', '.join(given + sorted(model_options))}"
        )
    tree = _run_tree(run)
    pred = run_prediction(
        tree, lambda spec, p: _evaluate(spec, p, theta_h, theta_d, phi_d), draws=draws, noise=noise
    )
    if draws is None:
        return pred.model
    return cast(np.ndarray, pred.mean), cast(np.ndarray, pred.sd)


def _run_tree(run: Run | xarray.DataTree | str | os.PathLike) -> xarray.DataTree:
    if isinstance(run, Run):
        return run.tree
    if isinstance(run, str | os.PathLike):
        return read_run(run).tree
    return run


@dataclass(frozen=True, eq=False)
class RunPrediction:
    """A run's model at given directions: posterior-mean model and predictive moments.

    Attributes
    ----------
    model : numpy.ndarray
        (..., 3) ρ of the model at the posterior mean of its parameters.
    mean, sd : numpy.ndarray or None
        (..., 3) posterior predictive mean and sd of ρ over :attr:`n_draws` draws (None
        without draws).
    n_draws : int
        Draws behind ``mean`` and ``sd`` (0 without draws).
    noise : bool
        Whether ``mean`` and ``sd`` include the log-space noise floor σ0.
    spec : ModelSpec
        The run's model.
    draw_index : numpy.ndarray
        Indices of the draws used, into the pooled (walker-major) draws.
    """

    model: np.ndarray
    mean: np.ndarray | None
    sd: np.ndarray | None
    n_draws: int
    noise: bool
    spec: ModelSpec
    draw_index: np.ndarray


def _check_run(tree: xarray.DataTree) -> tuple[ModelSpec, dict[str, Any]]:
    from bayesbrdf.core.errors import BadInput
    from bayesbrdf.inference.results import RUN_FORMAT, run_info
    from bayesbrdf.prediction import run_spec

    info = run_info(tree)
    fmt = info.get("run_format")
    if not isinstance(fmt, int) or fmt > RUN_FORMAT:
        raise BadInput(
            f"run format {fmt!r} is not one this version reads (<= {RUN_FORMAT}); the run was "
            f"written by bayesbrdf {info.get('bayesbrdf_version')}: upgrade to evaluate it"
        )
    if "posterior" not in tree.children:
        raise BadInput("the run has no posterior group; was it written by 'bayesbrdf fit'?")
    try:
        spec = run_spec(tree)
    except BadInput as e:
        raise BadInput(f"this version cannot evaluate the run's model: {e}") from None
    if "auto" in spec.effects:
        raise BadInput(f"the run's model {spec.name} still contains 'auto'; refit it")
    return spec, info


def even_draws(n_total: int, n: int) -> np.ndarray:
    """``n`` distinct indices evenly spaced over ``range(n_total)`` (first and last included).

    Raises
    ------
    BadInput
        For ``n`` < 1 or > ``n_total``.
    """
    from bayesbrdf.core.errors import BadInput

    if isinstance(n, bool) or not isinstance(n, int | np.integer) or not 1 <= n <= n_total:
        raise BadInput(f"draws must be an integer from 1 to {n_total} (the run's draws), got {n}")
    if n == 1:
        return np.array([0])
    return np.linspace(0, n_total - 1, int(n)).round().astype(int)


def run_prediction(
    run: Run | xarray.DataTree,
    evaluate_model: Callable[[ModelSpec, dict[str, float]], np.ndarray],
    *,
    draws: int | None = None,
    noise: bool = True,
) -> RunPrediction:
    """A run's posterior-mean model and, with ``draws``, its posterior predictive moments.

    The posterior-mean model is the model at the posterior mean of each parameter. With
    ``draws=N``, N draws evenly spaced over the pooled (walker-major) posterior draws are
    evaluated, ρ_s for draw s. With ``noise`` (the default) the predictive distribution is the
    fit's own noise model at a new direction, ``log(ρ + ε) ~ Normal(log(ρ_s + ε), σ0_s²)`` with
    the run's ε and its draws of σ0 (the per-observation measurement noise of the fitted data
    has no value at a new direction and is left out); its moments are exact (log-normal)::

        mean = (1/N) Σ_s (ρ_s + ε) exp(σ0_s²/2) − ε
        sd²  = (1/N) Σ_s (ρ_s + ε)² exp(2 σ0_s²) − (mean + ε)²

    With ``noise=False``: the mean and (population) sd of ρ_s over the draws, the uncertainty
    of the model alone. Where ρ_s = 0 at every draw (below the horizon) both are 0.

    Parameters
    ----------
    run : Run or xarray.DataTree
    evaluate_model : callable
        ``(spec, parameters) -> ρ`` of shape ``(..., 3)`` at the directions wanted (e.g.
        :func:`bayesbrdf.physics.lobes.evaluate_directions` with fixed directions).
    draws : int, optional
        Number of draws; None: the posterior-mean model only.
    noise : bool
        Include σ0 (normal likelihood only).

    Returns
    -------
    RunPrediction

    Raises
    ------
    BadInput
        For a run format or model this version cannot evaluate, ``draws`` < 1 or more than
        the run's draws, or ``noise`` with a likelihood other than ``normal`` (whose
        predictive moments of ρ are not those above: a Student-t has none, a mixture's
        weights are per fitted cell).
    """
    from bayesbrdf.core.errors import BadInput
    from bayesbrdf.prediction import posterior_draws, posterior_mean

    tree = run.tree if isinstance(run, Run) else run
    spec, info = _check_run(tree)
    names = spec.parameter_names
    theta = posterior_mean(tree, names)
    pooled = posterior_draws(tree, names)
    index = np.zeros(0, dtype=int)
    if draws is not None:
        index = even_draws(pooled.shape[0], draws)
        likelihood = str(info.get("likelihood", "normal"))
        if noise and likelihood != "normal":
            raise BadInput(
                f"the run's likelihood is {likelihood!r}: the predictive sd with the noise "
                "floor sigma0 is defined for the normal likelihood only; ask for the model's "
                "own uncertainty instead (noise=False; eval --no-noise)"
            )
        if noise and "sigma0" not in tree["posterior"].data_vars:
            raise BadInput(
                "the run's posterior has no sigma0: ask for the model's own uncertainty "
                "(noise=False; eval --no-noise)"
            )
    model = np.asarray(evaluate_model(spec, dict(zip(names, map(float, theta), strict=True))))
    if draws is None:
        return RunPrediction(model, None, None, 0, noise, spec, index)
    rho = np.stack(
        [
            np.asarray(evaluate_model(spec, dict(zip(names, map(float, x), strict=True))))
            for x in pooled[index]
        ]
    )  # (N, ..., 3)
    if noise:
        eps = float(info["eps"])
        sigma0 = posterior_draws(tree, ["sigma0"])[index, 0]
        s2 = (sigma0**2).reshape((-1,) + (1,) * (rho.ndim - 1))
        a = rho + eps
        first = np.mean(a * np.exp(0.5 * s2), axis=0)
        second = np.mean(a * a * np.exp(2.0 * s2), axis=0)
        mean = first - eps
        sd = np.sqrt(np.maximum(second - first * first, 0.0))
    else:
        mean, sd = rho.mean(axis=0), rho.std(axis=0)
    dark = np.all(rho == 0.0, axis=0)  # below the horizon: no light, no noise
    mean, sd = np.where(dark, 0.0, mean), np.where(dark, 0.0, sd)
    return RunPrediction(model, mean, sd, int(index.size), noise, spec, index)


def render_spheres(
    source: Source,
    run: Run | xarray.DataTree | None = None,
    *,
    n_draws: int = 32,
    seed: int = 0,
    **options: Any,
) -> Rendering:
    """Render a material and its fitted model on spheres under directional lights.

    Parameters
    ----------
    source : str, os.PathLike or BRDFTable
        The measured material.
    run : Run or xarray.DataTree, optional
        A fit of it: the model is rendered at the posterior mean, and the posterior sd over
        ``n_draws`` draws is a third image. Without it, a synthetic source's generating
        parameters are used.
    n_draws : int
        Posterior draws behind the sd image.
    seed : int
        Seed of the draw selection.
    **options
        ``lights`` (sequence of (θ, φ) in degrees) and ``size`` (pixels), passed to
        :func:`bayesbrdf.evaluation.render.render_spheres`.

    Returns
    -------
    Rendering
        The images, their exposure and the light angles.

    Raises
    ------
    BadInput
        Without a run for a source whose generating model is unknown.

    See Also
    --------
    bayesbrdf.plots.plot_spheres : The labelled figure.

    Examples
    --------
    >>> import bayesbrdf as bb
    >>> r = bb.render_spheres("synthetic:metal-no-diffraction", size=32)
    >>> r.size
    32
    """
    from bayesbrdf.evaluation.render import render_spheres as _render
    from bayesbrdf.prediction import posterior_model, truth_model

    table = _table(source)
    if run is not None:
        tree = run.tree if isinstance(run, Run) else run
        spec, theta, draws = posterior_model(tree, n_draws=n_draws, seed=seed)
        return _render(table, spec, theta, draws=draws, **options)
    spec, theta = truth_model(table)
    return _render(table, spec, theta, model_label="generating parameters", **options)
