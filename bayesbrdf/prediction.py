"""Predictions from a saved run: its model, posterior draws, and the posterior predictive maps.

A run (:mod:`bayesbrdf.inference.results`) stores its model (``attrs["model"]``), its posterior
in natural units and, in ``observed_data``, the data ``y = log(ρ̄ + ε)`` of every observed
(cell, channel) with the cell's indices in ``constant_data``. These helpers turn it back into
things to evaluate: the :class:`~bayesbrdf.physics.model.ModelSpec`, parameter arrays in the column
order of a plan, the source table (rebuilt from the run's provenance), and the posterior
predictive check over (θh, θd) that :func:`bayesbrdf.plots.plot_ppc` draws.
"""

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from bayesbrdf.core.errors import BadInput
from bayesbrdf.core.table import BRDFTable
from bayesbrdf.physics.model import ModelSpec
from bayesbrdf.reduction import Reduced

if TYPE_CHECKING:
    import xarray

__all__ = [
    "Predictive",
    "posterior_draws",
    "posterior_mean",
    "reduced_predictive",
    "run_spec",
    "run_table",
    "run_truth",
    "posterior_model",
    "truth_model",
]


def run_spec(run: "xarray.DataTree") -> ModelSpec:
    """The model a run was fitted with (``auto`` already resolved by the fit)."""
    from bayesbrdf.inference.results import run_info

    model = run_info(run).get("model")
    if not isinstance(model, dict) or "model" not in model:
        raise BadInput("the run has no 'model' attribute; was it written by 'bayesbrdf fit'?")
    return ModelSpec.from_dict(model)


def run_truth(run: "xarray.DataTree") -> dict[str, float] | None:
    """The generating parameters of a synthetic run's source (None for real data)."""
    from bayesbrdf.inference.results import run_info

    truth = run_info(run).get("truth")
    if not isinstance(truth, dict):
        return None
    return {str(k): float(v) for k, v in (truth.get("parameters") or {}).items()}


def _columns(run: "xarray.DataTree", names) -> list[np.ndarray]:
    post = run["posterior"]
    missing = [n for n in names if n not in post.data_vars]
    if missing:
        raise BadInput(f"the run's posterior has no variable {missing[0]!r}")
    return [np.asarray(post[n].values, dtype=float).reshape(-1) for n in names]


def posterior_draws(
    run: "xarray.DataTree", names, *, n: int | None = None, seed: int = 0
) -> np.ndarray:
    """Posterior draws as an (S, P) array, columns in the order of ``names``.

    Parameters
    ----------
    run : xarray.DataTree
    names : sequence of str
        Posterior variables (e.g. ``plan.parameter_names``).
    n : int, optional
        Draw this many distinct (walker, draw) pairs at random (all of them if there are
        fewer); None: every draw, walker-major.
    seed : int
        Seed of the selection.
    """
    x = np.stack(_columns(run, names), axis=1)
    if n is not None and n < x.shape[0]:
        idx = np.random.default_rng(seed).choice(x.shape[0], size=n, replace=False)
        x = x[np.sort(idx)]
    return np.ascontiguousarray(x)


def posterior_mean(run: "xarray.DataTree", names) -> np.ndarray:
    """(P,) posterior means of ``names``."""
    return np.array([c.mean() for c in _columns(run, names)])


def posterior_model(
    run: "xarray.DataTree", *, n_draws: int, seed: int
) -> tuple[ModelSpec, np.ndarray, np.ndarray]:
    """A run's model at its posterior mean, with ``n_draws`` posterior draws (rows).

    Returns
    -------
    tuple
        ``(spec, theta, draws)``: theta (P,) and draws (n_draws, P) in the order of
        ``spec.parameter_names``.
    """
    spec = run_spec(run)
    names = spec.parameter_names
    return spec, posterior_mean(run, names), posterior_draws(run, names, n=n_draws, seed=seed)


def truth_model(table: BRDFTable) -> tuple[ModelSpec, np.ndarray]:
    """The generating model and parameters of a synthetic table.

    Raises
    ------
    BadInput
        For a table without a known truth (not synthetic): a model needs a fit of it then.
    """
    from bayesbrdf.io.synthetic import spec_from_truth

    truth = table.provenance.get("truth")
    if not isinstance(truth, dict):
        raise BadInput(
            f"{table.name}: no known model for this source; give run=RUN.nc (a fit of it)"
        )
    spec = spec_from_truth(truth, where=table.name)
    return spec, np.array([truth["parameters"][n] for n in spec.parameter_names])


def run_table(run: "xarray.DataTree", *, nbrdf_weights=None) -> BRDFTable:
    """The BRDF table a run was fitted to, rebuilt from its provenance.

    A synthetic source is re-synthesised from its stored truth (noise and seed included, so the
    table is the same); other sources are reopened from ``attrs["source"]`` (a MERL file that
    must still exist, or ``nbrdf:NAME``).

    Raises
    ------
    BadInput
        When the source cannot be reopened.
    """
    from bayesbrdf.inference.results import run_info
    from bayesbrdf.io.sources import open_source
    from bayesbrdf.io.synthetic import table_from_truth

    info = run_info(run)
    truth = info.get("truth")
    if isinstance(truth, dict):
        return table_from_truth(truth, where="the run's truth")
    source = info.get("source")
    if not source:
        raise BadInput("the run does not say which source it was fitted to")
    return open_source(str(source), nbrdf_weights=nbrdf_weights)


@dataclass(frozen=True, eq=False)
class Predictive:
    """Posterior predictive check of a run on the reduced grid.

    Arrays are (90, 90, 3) over ``(θh, θd, channel)``; cells without an observation hold NaN.

    Attributes
    ----------
    theta_h, theta_d : numpy.ndarray
        (90,) cell angles, radians.
    y : numpy.ndarray
        The observed ``log(ρ̄ + ε)`` (the run's ``observed_data``).
    m : numpy.ndarray
        Posterior mean of the model's ``log(ρ̄ + ε)`` over ``n_draws`` draws.
    m_sd : numpy.ndarray
        Its posterior sd.
    s : numpy.ndarray
        Likelihood sd ``sqrt(σ0² + s_noise²)`` (posterior mean of σ0²).
    z : numpy.ndarray
        Standardised residual ``(y − m) / s``.
    observed : numpy.ndarray
        (90, 90, 3) bool, where ``y`` exists.
    n_draws : int
    name : str
        The run's source.
    """

    theta_h: np.ndarray
    theta_d: np.ndarray
    y: np.ndarray
    m: np.ndarray
    m_sd: np.ndarray
    s: np.ndarray
    z: np.ndarray
    observed: np.ndarray
    n_draws: int
    name: str = ""

    def summary(self) -> dict[str, float]:
        """RMS of z, share of |z| > 3, and the mean |y − m| over observations."""
        z = self.z[self.observed]
        return {
            "z_rms": float(np.sqrt(np.mean(z**2))),
            "share_abs_z_gt_3": float(np.mean(np.abs(z) > 3.0)),
            "mean_abs_residual": float(np.mean(np.abs((self.y - self.m)[self.observed]))),
        }


def reduced_predictive(
    run: "xarray.DataTree",
    reduced: Reduced | None = None,
    *,
    n_draws: int = 32,
    seed: int = 0,
) -> Predictive:
    """Posterior predictive maps of a run: observed y, posterior-mean model, residual.

    The model is evaluated by a plan on the run's own reduced scene (the φd treatment of the
    fit, ``attrs["options"]["phi_mode"]``) at ``n_draws`` posterior draws; the observed y come
    from the run's ``observed_data``.

    Parameters
    ----------
    run : xarray.DataTree
    reduced : Reduced, optional
        The reduced data the run was fitted to (``FitOutput.reduced``); default: rebuilt with
        :func:`run_table` and :func:`bayesbrdf.reduction.reduce_table`.
    n_draws : int
        Posterior draws to evaluate.
    seed : int
        Seed of the draw selection.

    Raises
    ------
    BadInput
        When the reduced data do not reproduce the run's observations (another source).
    """
    from bayesbrdf.evaluation.plan import ReducedScene, compile_plan
    from bayesbrdf.inference.results import run_info
    from bayesbrdf.reduction import reduce_table

    if n_draws < 1:
        raise BadInput(f"n_draws must be >= 1, got {n_draws}")
    info = run_info(run)
    if reduced is None:
        reduced = reduce_table(run_table(run))
    options = info.get("options") or {}
    scene = ReducedScene(
        reduced,
        phi_mode=options.get("phi_mode", "tabulated"),
        K=int(options.get("phi_samples", 4)),
    )
    spec = run_spec(run)
    eps = float(info.get("eps", reduced.eps))
    plan = compile_plan(spec, scene, eps=eps)

    obs = run["observed_data"]
    const = run["constant_data"]
    ih = np.asarray(const["cell_i_theta_h"].values, dtype=int)
    id_ = np.asarray(const["cell_i_theta_d"].values, dtype=int)
    ch = np.asarray(obs["obs_channel"].values, dtype=int)
    y_obs = np.asarray(obs["y"].values, dtype=float)
    s2_noise = np.asarray(const["s2_noise"].values, dtype=float)

    shape = (reduced.theta_h.size, reduced.theta_d.size, 3)
    if not np.all(reduced.valid[ih, id_, ch]) or not np.allclose(
        reduced.y[ih, id_, ch], y_obs, rtol=0.0, atol=1e-9
    ):
        raise BadInput(
            "the reduced data do not reproduce the run's observed y; give the data the run "
            "was fitted to"
        )

    point = np.full(shape[:2], -1, dtype=int)
    point[scene.cells[:, 0], scene.cells[:, 1]] = np.arange(len(scene.cells))
    p = point[ih, id_]
    if np.any(p < 0):
        raise BadInput("the run observes cells outside the reduced scene")

    draws = posterior_draws(run, plan.parameter_names, n=n_draws, seed=seed)
    log_m = np.log(plan.evaluate(draws) + eps)[:, p, ch]  # (S, n_obs)
    has_sigma0 = "sigma0" in run["posterior"].data_vars
    sigma0_sq = float(np.mean(_columns(run, ["sigma0"])[0] ** 2)) if has_sigma0 else 0.0
    s_obs = np.sqrt(sigma0_sq + s2_noise)

    def grid(values: np.ndarray) -> np.ndarray:
        out = np.full(shape, np.nan)
        out[ih, id_, ch] = values
        return out

    m_mean = log_m.mean(axis=0)
    observed = np.zeros(shape, dtype=bool)
    observed[ih, id_, ch] = True
    return Predictive(
        theta_h=np.asarray(reduced.theta_h, dtype=float).copy(),
        theta_d=np.asarray(reduced.theta_d, dtype=float).copy(),
        y=grid(y_obs),
        m=grid(m_mean),
        m_sd=grid(log_m.std(axis=0)),
        s=grid(s_obs),
        z=grid((y_obs - m_mean) / s_obs),
        observed=observed,
        n_draws=int(draws.shape[0]),
        name=str(info.get("source", "")),
    )
