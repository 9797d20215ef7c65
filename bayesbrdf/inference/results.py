"""Posterior runs as arviz DataTrees in NetCDF: build, write, read, summarise, LOO (DESIGN §6-8).

A run (:func:`build_run`) has the groups

- ``posterior``: dims ``(chain, draw)`` with chain = walker over all ensembles (as
  ``arviz_base.from_emcee`` does) and a coordinate ``ensemble`` on ``chain``; one variable per
  parameter in natural units, plus derived quantities;
- ``sample_stats``: ``lp`` (chain, draw), the log posterior in sampler coordinates, and
  ``acceptance`` (chain), each walker's acceptance fraction;
- ``observed_data`` and ``constant_data``: the arrays given;
- ``log_likelihood``: the pointwise log likelihood of the observed variable, recomputed on at
  most :data:`MAX_LOO_DRAWS` draws evenly spaced over the pooled posterior (walker-major
  order), stored as float32 with dims ``(chain, draw, *obs_dims)``, one chain; coordinates
  ``source_chain`` and ``source_draw`` on ``draw`` say where each draw comes from;

and root attributes: :data:`RUN_MARKER` (``bayesbrdf_version``), ``run_format``,
``created_at``, ``sampling`` (the sampler's settings, τ, burn-in, convergence diagnostics) and
whatever provenance the caller adds. Nested values are stored as JSON strings (non-finite
numbers as null) and listed in the ``json_attrs`` attribute; :func:`run_info` decodes them.

Files are written atomically with the h5netcdf engine and open with plain
``xarray.open_datatree(path)`` and ``arviz_base.convert_to_datatree(path)``.

LOO. Because the ``log_likelihood`` draws are a thinned subset of the posterior, arviz's default
relative efficiency (mean posterior ESS over the number of log-likelihood draws) would exceed 1.
:func:`compute_loo` passes ``r_eff = min(1, mean posterior ESS / S)`` for the S stored draws
instead; pass its ``ELPDData`` (not the DataTree) to ``arviz_stats.compare``.
"""

import datetime
import json
import math
from collections.abc import Callable, Mapping, Sequence
from importlib import metadata
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import numpy as np

import bayesbrdf
from bayesbrdf.core.atomic import atomic_path
from bayesbrdf.core.errors import BadInput, WorkFailed
from bayesbrdf.inference import diagnostics

if TYPE_CHECKING:
    import xarray

    from bayesbrdf.inference.psis import LooResult
    from bayesbrdf.inference.sampling import SamplingResult

__all__ = [
    "CI_PROB",
    "HIGH_K",
    "MAX_LOO_DRAWS",
    "RUN_MARKER",
    "build_run",
    "compute_loo",
    "loo_summary",
    "pointwise_elpd",
    "read_run",
    "run_info",
    "summarize",
    "thinned_indices",
    "write_run",
]

#: Root attribute that marks a bayesbrdf run file (its value is the package version).
RUN_MARKER = "bayesbrdf_version"
RUN_FORMAT = 1
#: Upper bound on the draws of the ``log_likelihood`` group.
MAX_LOO_DRAWS = 500
#: Probability of the reported highest-density intervals.
CI_PROB = 0.94
#: Pareto k above which a LOO observation counts as a high-k one.
HIGH_K = 0.7


# ---- attributes -------------------------------------------------------------------------------


def _jsonable(value: Any) -> Any:
    """Plain Python containers and numbers; non-finite floats -> None (strict JSON)."""
    if isinstance(value, Mapping):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple | np.ndarray):
        return [_jsonable(v) for v in (value.tolist() if isinstance(value, np.ndarray) else value)]
    if isinstance(value, bool | np.bool_):
        return bool(value)
    if isinstance(value, int | np.integer):
        return int(value)
    if isinstance(value, float | np.floating):
        return float(value) if math.isfinite(value) else None
    if value is None or isinstance(value, str):
        return value
    return str(value)


def _encode_attrs(attrs: Mapping[str, Any]) -> dict[str, Any]:
    """NetCDF-safe attributes: str and numbers as they are, everything else as JSON."""
    out: dict[str, Any] = {}
    encoded = []
    for key, value in attrs.items():
        if isinstance(value, str):
            out[key] = value
        elif isinstance(value, bool | np.bool_):
            out[key] = int(value)
        elif isinstance(value, int | float | np.integer | np.floating):
            out[key] = value.item() if isinstance(value, np.generic) else value
        else:
            out[key] = json.dumps(_jsonable(value), allow_nan=False)
            encoded.append(key)
    out["json_attrs"] = json.dumps(encoded)
    return out


def run_info(dt: "xarray.DataTree") -> dict[str, Any]:
    """The root attributes of a run, with JSON-encoded ones decoded.

    Parameters
    ----------
    dt : xarray.DataTree
        A run from :func:`build_run` or :func:`read_run`.

    Returns
    -------
    dict
        E.g. ``run_info(dt)["sampling"]["converged"]``.
    """
    attrs = dict(dt.attrs)
    encoded = json.loads(attrs.pop("json_attrs", "[]"))
    info: dict[str, Any] = {}
    for key, value in attrs.items():
        info[cast(str, key)] = json.loads(value) if key in encoded else _jsonable(value)
    return info


# ---- building ---------------------------------------------------------------------------------


def _is_dims_array(value: Any) -> bool:
    """Whether ``value`` is a ``(dims, array)`` tuple (dims: a str or a sequence of str)."""
    if not (isinstance(value, tuple) and len(value) == 2):
        return False
    dims = value[0]
    return isinstance(dims, str) or (
        isinstance(dims, tuple | list) and all(isinstance(d, str) for d in dims)
    )


def _dataset(variables: Mapping[str, Any], what: str) -> "xarray.Dataset":
    """Variables given as arrays (dims ``NAME_dim_i``) or as ``(dims, array)`` tuples."""
    import xarray as xr

    data_vars = {}
    for name, value in variables.items():
        if _is_dims_array(value):
            dims, array = value
            dims = (dims,) if isinstance(dims, str) else tuple(dims)
            array = np.asarray(array)
        else:
            array = np.asarray(value)
            dims = tuple(f"{name}_dim_{i}" for i in range(array.ndim))
        if len(dims) != array.ndim:
            raise ValueError(f"{what} {name!r}: {len(dims)} dims for a {array.ndim}-d array")
        data_vars[name] = (dims, array)
    return xr.Dataset(data_vars)


def thinned_indices(n_total: int, n_max: int) -> np.ndarray:
    """At most ``n_max`` distinct indices evenly spaced over ``range(n_total)``."""
    n = min(n_total, n_max)
    return np.unique(np.linspace(0, n_total - 1, n).round().astype(int))


def build_run(
    result: "SamplingResult",
    *,
    names: Sequence[str],
    to_natural: Callable[[np.ndarray], np.ndarray],
    observed: Mapping[str, Any],
    constant: Mapping[str, Any],
    log_likelihood_fn: Callable[[np.ndarray], np.ndarray],
    derived: Callable[[np.ndarray], Mapping[str, np.ndarray]] | None = None,
    attrs: Mapping[str, Any] | None = None,
    obs_name: str = "y",
    max_loo_draws: int = MAX_LOO_DRAWS,
) -> "xarray.DataTree":
    """Assemble the posterior DataTree of a run (module docstring).

    Parameters
    ----------
    result : SamplingResult
        From :func:`bayesbrdf.inference.sampling.sample_ensembles`.
    names : sequence of str
        The P parameter names, in the order of the last axis of ``result.chains``.
    to_natural : callable
        Sampler coordinates (..., P) -> natural units (..., P), e.g.
        ``PriorSet.from_unconstrained``.
    observed : mapping
        ``observed_data`` variables: arrays, or ``(dims, array)`` tuples. Must contain
        ``obs_name``, the data the likelihood is about.
    constant : mapping
        ``constant_data`` variables, in the same form (grids, masks, priors π, ...).
    log_likelihood_fn : callable
        Natural parameters (S, P) -> pointwise log likelihood (S, n_obs) of ``obs_name``, with
        n_obs = ``observed[obs_name].size`` in C order.
    derived : callable, optional
        Natural parameters (S, P) -> ``{name: (S,) or (S, ...) array}`` of derived quantities
        (e.g. ``sigma_rms``), added to ``posterior``.
    attrs : mapping, optional
        Provenance for the root attributes (source, sha256, model, priors, seed, timings, ...).
    obs_name : str, default "y"
        The observed variable that ``log_likelihood`` refers to.
    max_loo_draws : int, default :data:`MAX_LOO_DRAWS`
        Upper bound on the draws of ``log_likelihood``.

    Returns
    -------
    xarray.DataTree

    Raises
    ------
    ValueError
        For inconsistent shapes or names.
    WorkFailed
        When parameters, derived quantities or log likelihoods are NaN or infinite.
    """
    import xarray as xr

    names = tuple(names)
    z = np.asarray(result.chains, dtype=float)
    if z.ndim != 3 or z.shape[2] != len(names):
        raise ValueError(
            f"result.chains has shape {z.shape}, expected (chains, draws, {len(names)})"
        )
    n_chain, n_draw, n_par = z.shape
    if n_draw < 1:
        raise ValueError("result has no kept draws")
    x = np.asarray(to_natural(z), dtype=float)
    if x.shape != z.shape:
        raise ValueError(f"to_natural returned shape {x.shape} for input {z.shape}")
    if not np.all(np.isfinite(x)):
        raise WorkFailed(f"{int((~np.isfinite(x)).sum())} posterior values are NaN or infinite")
    flat = x.reshape(-1, n_par)

    coords = {
        "chain": np.arange(n_chain),
        "draw": np.arange(n_draw),
        "ensemble": ("chain", np.asarray(result.ensemble, dtype=int)),
    }
    post_vars: dict[str, tuple[tuple[str, ...], np.ndarray]] = {
        name: (("chain", "draw"), x[..., i]) for i, name in enumerate(names)
    }
    if derived is not None:
        for dname, values in derived(flat).items():
            if dname in post_vars:
                raise ValueError(f"derived quantity {dname!r} clashes with a parameter name")
            values = np.asarray(values, dtype=float)
            if values.shape[:1] != (flat.shape[0],):
                raise ValueError(f"derived {dname!r} has shape {values.shape}, expected (S, ...)")
            if np.isnan(values).any():
                raise WorkFailed(f"derived quantity {dname!r} is NaN at some posterior draws")
            extra = tuple(f"{dname}_dim_{i}" for i in range(values.ndim - 1))
            post_vars[dname] = (
                ("chain", "draw", *extra),
                values.reshape(n_chain, n_draw, *values.shape[1:]),
            )
    emcee_version = metadata.version("emcee")
    posterior = xr.Dataset(
        post_vars,
        coords=coords,
        attrs={"inference_library": "emcee", "inference_library_version": emcee_version},
    )

    sample_stats = xr.Dataset(
        {
            "lp": (("chain", "draw"), np.asarray(result.lp, dtype=float)),
            "acceptance": (("chain",), np.asarray(result.acceptance, dtype=float)),
        },
        coords=coords,
    )

    observed_ds = _dataset(observed, "observed")
    if obs_name not in observed_ds:
        raise ValueError(f"observed must contain {obs_name!r}, the variable of the likelihood")
    y = observed_ds[obs_name]
    if not np.all(np.isfinite(y.values)):
        raise WorkFailed(f"observed {obs_name!r} has NaN or infinite values")

    idx = thinned_indices(flat.shape[0], max_loo_draws)
    ll = np.asarray(log_likelihood_fn(flat[idx]), dtype=float)
    if ll.shape != (idx.size, y.size):
        raise ValueError(
            f"log_likelihood_fn returned shape {ll.shape}, expected ({idx.size}, {y.size})"
        )
    if not np.all(np.isfinite(ll)):
        raise WorkFailed(
            f"log likelihood is NaN or infinite at {int((~np.isfinite(ll)).sum())} of {ll.size} "
            f"(draw, observation) pairs of posterior draws"
        )
    ll32 = ll.astype(np.float32).reshape(1, idx.size, *y.shape)
    log_likelihood = xr.Dataset(
        {obs_name: (("chain", "draw", *y.dims), ll32)},
        coords={
            "chain": [0],
            "draw": np.arange(idx.size),
            "source_chain": ("draw", idx // n_draw),
            "source_draw": ("draw", idx % n_draw),
        },
    )

    root = {
        RUN_MARKER: bayesbrdf.__version__,
        "run_format": RUN_FORMAT,
        "created_at": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "sampling": result.to_dict(),
        **dict(attrs or {}),
    }
    return xr.DataTree.from_dict(
        {
            "/": xr.Dataset(attrs=_encode_attrs(root)),
            "posterior": posterior,
            "sample_stats": sample_stats,
            "observed_data": observed_ds,
            "constant_data": _dataset(constant, "constant"),
            "log_likelihood": log_likelihood,
        }
    )


# ---- files ------------------------------------------------------------------------------------


def write_run(path: str | Path, dt: "xarray.DataTree") -> Path:
    """Write a run to NetCDF (h5netcdf engine), atomically: a failure leaves no partial file.

    Parameters
    ----------
    path : str or pathlib.Path
        Destination ``.nc`` file; a previous file there stays intact until the new one is
        complete.
    dt : xarray.DataTree
        The run.

    Returns
    -------
    pathlib.Path

    Raises
    ------
    BadInput
        When the destination directory does not exist.
    """
    path = Path(path)
    if not path.parent.is_dir():
        raise BadInput(f"cannot write {path}: directory {path.parent} does not exist")
    with atomic_path(path) as tmp:
        dt.to_netcdf(tmp, engine="h5netcdf")
    return path


def read_run(path: str | Path) -> "xarray.DataTree":
    """Read a run written by :func:`write_run`, fully into memory.

    Raises
    ------
    BadInput
        One line for a missing or unreadable file, or a NetCDF file that is not a bayesbrdf
        run (no :data:`RUN_MARKER` attribute).
    """
    import xarray as xr

    path = Path(path)
    hint = "give a .nc file written by 'bayesbrdf fit --out'"
    if not path.exists():
        raise BadInput(f"run file {path} does not exist; {hint}")
    if not path.is_file():
        raise BadInput(f"run file {path} is not a file; {hint}")
    try:
        with xr.open_datatree(path, engine="h5netcdf") as tree:
            dt = tree.load()
    except (OSError, ValueError, KeyError, TypeError, RuntimeError) as e:
        reason = " ".join(str(e).split()) or type(e).__name__
        raise BadInput(f"cannot read run file {path}: {reason}; {hint}") from None
    if RUN_MARKER not in dt.attrs:
        raise BadInput(f"{path} is not a bayesbrdf run (no {RUN_MARKER!r} attribute); {hint}")
    return dt


# ---- summaries --------------------------------------------------------------------------------


def _scalar_names(dt: "xarray.DataTree", names: Sequence[str] | None) -> list[str]:
    if "posterior" not in dt.children:
        raise BadInput("the run has no posterior group")
    post = dt["posterior"]
    scalar = [cast(str, n) for n, v in post.data_vars.items() if v.dims == ("chain", "draw")]
    if names is None:
        return scalar
    missing = [n for n in names if n not in scalar]
    if missing:
        raise BadInput(
            f"no scalar posterior variable {missing[0]!r} in the run; available: "
            f"{', '.join(scalar)}"
        )
    return list(names)


def summarize(dt: "xarray.DataTree", names: Sequence[str] | None = None) -> dict[str, dict]:
    """Posterior summary per parameter, through arviz-stats.

    Parameters
    ----------
    dt : xarray.DataTree
        A run.
    names : sequence of str, optional
        Scalar posterior variables to summarise (default: all of them).

    Returns
    -------
    dict
        name -> ``{mean, sd, hdi_low, hdi_high, ess_bulk, ess_tail, r_hat, nested_r_hat}``:
        the 94 % highest-density interval (``ci_kind="hdi"``, ``ci_prob=0.94``), bulk and tail
        ESS (tail at the 5 % and 95 % quantiles), rank-normalised split R-hat over walkers,
        and nested R-hat over the ensembles (None without an ``ensemble`` coordinate with at
        least two ensembles).
    """
    import arviz_stats

    names = _scalar_names(dt, names)
    table = arviz_stats.summary(
        dt,
        var_names=names,
        kind="stats",
        ci_kind="hdi",
        ci_prob=CI_PROB,
        fmt="wide",
        round_to="none",
    )
    low, high = f"hdi{round(CI_PROB * 100)}_lb", f"hdi{round(CI_PROB * 100)}_ub"
    post = dt["posterior"]
    ensemble = post.coords["ensemble"].values if "ensemble" in post.coords else None
    # The ensembles when nested R-hat is defined (at least two of them), else None.
    nested = ensemble if ensemble is not None and len(np.unique(ensemble)) >= 2 else None
    out = {}
    for name in names:
        draws = np.asarray(post[name].values, dtype=float)
        nrh = diagnostics.nested_rhat(draws, nested) if nested is not None else None
        out[name] = {
            "mean": float(table.loc[name, "mean"]),
            "sd": float(table.loc[name, "sd"]),
            "hdi_low": float(table.loc[name, low]),
            "hdi_high": float(table.loc[name, high]),
            "ess_bulk": float(diagnostics.ess_bulk(draws)),
            "ess_tail": float(diagnostics.ess_tail(draws)),
            "r_hat": float(diagnostics.rhat(draws)),
            "nested_r_hat": nrh,
        }
    return out


def _reff(dt: "xarray.DataTree", n_samples: int) -> float:
    """Relative efficiency of the stored log-likelihood draws (module docstring)."""
    import arviz_stats

    post = dt["posterior"]
    ess = [
        float(arviz_stats.ess(np.asarray(post[n].values, dtype=float), method="mean"))
        for n in _scalar_names(dt, None)
    ]
    ess = [e for e in ess if math.isfinite(e)]
    if not ess:
        return 1.0
    return float(min(1.0, np.mean(ess) / n_samples))


#: Observations per block of :func:`compute_loo`: bounds the generalised Pareto fit's
#: (observations, ~38, tail) temporaries to ~80 MB at 500 draws.
LOO_BLOCK = 2048


def compute_loo(dt: "xarray.DataTree", *, block: int = LOO_BLOCK) -> "LooResult":
    """PSIS-LOO of a run, pointwise, with the r_eff of the thinned draws.

    Uses :func:`bayesbrdf.inference.psis.psis_loo`, the estimator of ``arviz_stats.loo``
    vectorised over observations (arviz-stats loops over the ~20,000 observations of a MERL
    fit in Python, which takes about a minute), ``block`` observations at a time: every
    observation's estimate is independent of the others', and whole-run temporaries of the
    Pareto fit would take ~1.4 GB for a 44 MB run. The log likelihoods are read from the file
    block by block when ``dt`` is lazily opened.

    Parameters
    ----------
    dt : xarray.DataTree
        A run with a ``log_likelihood`` group.
    block : int, default :data:`LOO_BLOCK`
        Observations per block.

    Returns
    -------
    LooResult

    Raises
    ------
    BadInput
        When the run has no ``log_likelihood`` group.
    """
    from bayesbrdf.inference.psis import LooResult, psis_loo

    if "log_likelihood" not in dt.children:
        raise BadInput("the run has no log_likelihood group; LOO needs one")
    ll = dt["log_likelihood"]
    (var,) = list(ll.data_vars)
    da = ll[var]
    n_samples = int(da.shape[0] * da.shape[1])
    n_obs = int(np.prod(da.shape[2:], dtype=int))
    reff = _reff(dt, n_samples)
    whole = None if da.ndim == 3 else np.asarray(da.values).reshape(n_samples, n_obs)
    block = max(1, int(block))
    elpd_blocks: list[np.ndarray] = []
    pareto_k, lppd = [], 0.0
    good_k = float("nan")
    for start in range(0, n_obs, block):
        stop = min(start + block, n_obs)
        if whole is None:  # (chain, draw, obs): read only this block
            values = da.isel({da.dims[2]: slice(start, stop)}).values
        else:
            values = whole[:, start:stop]
        part = psis_loo(np.asarray(values, dtype=float).reshape(n_samples, -1), reff=reff)
        elpd_blocks.append(part.elpd_i)
        pareto_k.append(part.pareto_k)
        lppd += part.p_loo + part.elpd
        good_k = part.good_k
    elpd_i = np.concatenate(elpd_blocks)
    elpd = float(elpd_i.sum())
    return LooResult(
        elpd=elpd,
        se=float(np.sqrt(n_obs * np.var(elpd_i, ddof=1))) if n_obs > 1 else 0.0,
        p_loo=float(lppd - elpd),
        elpd_i=elpd_i,
        pareto_k=np.concatenate(pareto_k),
        good_k=good_k,
        n_samples=n_samples,
    )


def loo_summary(dt: "xarray.DataTree") -> dict[str, Any]:
    """LOO estimate and its reliability.

    Returns
    -------
    dict
        ``elpd``, ``se``, ``p_loo``, ``pareto_k_max``, ``n_high_k`` (observations with
        k > 0.7), ``k_threshold`` (arviz's sample-size-dependent threshold,
        min(1 - 1/log10(S), 0.7)), ``reliable`` (every k <= that threshold), ``n_draws``,
        ``n_obs``.
    """
    res = compute_loo(dt)
    k = res.pareto_k
    k_max = float(np.max(k))
    return {
        "elpd": float(res.elpd),
        "se": float(res.se),
        "p_loo": float(res.p_loo),
        "pareto_k_max": k_max,
        "n_high_k": int(np.sum(k > HIGH_K)),
        "k_threshold": float(res.good_k),
        "reliable": bool(k_max <= res.good_k),
        "n_draws": int(res.n_samples),
        "n_obs": int(res.elpd_i.size),
    }


def pointwise_elpd(dt: "xarray.DataTree") -> np.ndarray:
    """Pointwise LOO ELPD, flattened in C order of the observed variable's dims (float64).

    Two runs on the same observations give paired differences ``a - b`` whose standard error
    is ``sqrt(n) * std(a - b)`` (DESIGN §7).
    """
    return compute_loo(dt).elpd_i
