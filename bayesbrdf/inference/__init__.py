"""Bayesian inference machinery that does not depend on the physics (DESIGN §6).

- :mod:`~bayesbrdf.inference.priors`: named priors, sampling coordinates, TOML overrides.
- :mod:`~bayesbrdf.inference.diagnostics`: nested R-hat, ESS, R-hat, autocorrelation time.
- :mod:`~bayesbrdf.inference.sampling`: K emcee ensembles in chunks until converged.
- :mod:`~bayesbrdf.inference.moves`: the emcee moves (DE + stretch; surrogate transitions).
- :mod:`~bayesbrdf.inference.surrogate`: the pilot-fitted surrogate of the log posterior.
- :mod:`~bayesbrdf.inference.schedule`: when each ensemble refits its surrogate, and uses it.
- :mod:`~bayesbrdf.inference.results`: posterior DataTree, NetCDF files, summaries, LOO.

Importing this package costs numpy only: emcee, arviz, xarray, h5py and tqdm are imported by
the functions that use them.
"""

from bayesbrdf.inference.diagnostics import convergence, nested_rhat, nested_rhat_params
from bayesbrdf.inference.priors import Prior, PriorSet, default_priors, load_priors
from bayesbrdf.inference.results import (
    build_run,
    compute_loo,
    loo_summary,
    pointwise_elpd,
    read_run,
    run_info,
    summarize,
    write_run,
)
from bayesbrdf.inference.sampling import SamplingResult, sample_ensembles

__all__ = [
    "Prior",
    "PriorSet",
    "SamplingResult",
    "build_run",
    "compute_loo",
    "convergence",
    "default_priors",
    "load_priors",
    "loo_summary",
    "nested_rhat",
    "nested_rhat_params",
    "pointwise_elpd",
    "read_run",
    "sample_ensembles",
    "run_info",
    "summarize",
    "write_run",
]
