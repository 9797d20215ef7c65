"""Convergence diagnostics for many short chains: nested R-hat, ESS, R-hat, autocorrelation time.

Nested R-hat (Margossian, Hoffman, Sountsov, Riou-Durand, Vehtari & Gelman, "Nested R-hat:
assessing the convergence of Markov chain Monte Carlo when running many short chains",
Bayesian Analysis 2024, arXiv:2110.13017) groups chains into K *superchains* of M chains each,
every chain with N draws, θ[n, m, k]:

- chain means ``θ̄.mk = (1/N) Σ_n θ[n, m, k]``; superchain means ``θ̄..k = (1/M) Σ_m θ̄.mk``;
  the overall mean ``θ̄... = (1/K) Σ_k θ̄..k``.
- between-superchain variance ``B̂ν = 1/(K-1) Σ_k (θ̄..k - θ̄...)²``.
- within superchain k: between-chain ``B̃k = 1/(M-1) Σ_m (θ̄.mk - θ̄..k)²`` (0 when M = 1) and
  within-chain ``W̃k = (1/M) Σ_m 1/(N-1) Σ_n (θ[n, m, k] - θ̄.mk)²`` (0 when N = 1).
- within-superchain variance ``Ŵν = (1/K) Σ_k (B̃k + W̃k)``.
- ``nR̂ = sqrt(1 + B̂ν / Ŵν)``.

All variances use the unbiased (n - 1) denominators, as in the paper (and in the R package
``posterior``'s ``rhat_nested``). With M = 1 it reduces to the classic (non-split) R-hat without
its (N-1)/N factor: ``nR̂² = R̂² + 1/N``. Chains that all start from the same point within a
superchain (as an emcee ensemble's walkers start from a small ball) are the design the paper
was made for: ensembles are superchains, walkers are chains.

Degenerate input: when Ŵν = 0 (no variance within any superchain) nR̂ is ``inf``, so a stuck
sampler never looks converged; NaN or infinite draws raise :class:`~bayesbrdf.core.errors.BadInput`.

ESS (bulk and tail) and the rank-normalised split R-hat come from arviz-stats (Vehtari et al.
2021), on arrays shaped (chain, draw) or (chain, draw, P). The tail ESS uses the 5 % and 95 %
quantiles, as in Vehtari et al. (arviz-stats 1.x otherwise derives them from its 89 % default
interval). The integrated autocorrelation time comes from ``emcee.autocorr.integrated_time``.
"""

import logging
from collections.abc import Sequence

import numpy as np

from bayesbrdf.core.errors import BadInput

__all__ = [
    "TAIL_PROB",
    "convergence",
    "ess_bulk",
    "ess_tail",
    "integrated_time",
    "nested_rhat",
    "nested_rhat_params",
    "rhat",
]

#: Quantiles of the tail ESS (Vehtari et al. 2021).
TAIL_PROB = (0.05, 0.95)


def _finite(draws: np.ndarray, what: str) -> np.ndarray:
    draws = np.asarray(draws, dtype=float)
    bad = ~np.isfinite(draws)
    if bad.any():
        raise BadInput(
            f"{what}: {int(bad.sum())} of {draws.size} draws are NaN or infinite; "
            f"diagnostics need finite draws"
        )
    return draws


def nested_rhat_params(draws: np.ndarray, superchain: np.ndarray) -> np.ndarray:
    """Nested R-hat of every parameter.

    Parameters
    ----------
    draws : numpy.ndarray, shape (chains, draws, P)
        Draws of P parameters.
    superchain : numpy.ndarray of int, shape (chains,)
        Superchain label of each chain; every superchain must hold the same number of chains,
        and there must be at least two superchains.

    Returns
    -------
    numpy.ndarray, shape (P,)
        nR̂ per parameter (module docstring); ``inf`` where Ŵν = 0.

    Raises
    ------
    BadInput
        For wrong shapes, non-finite draws, fewer than two superchains, superchains of unequal
        size, or superchains with a single chain of a single draw (no variance to compare).
    """
    draws = _finite(draws, "nested R-hat")
    if draws.ndim != 3:
        raise BadInput(f"nested R-hat: draws must be (chains, draws, P), got shape {draws.shape}")
    n_chains, n_draws, _ = draws.shape
    superchain = np.asarray(superchain)
    if superchain.shape != (n_chains,) or not np.issubdtype(superchain.dtype, np.integer):
        raise BadInput(
            f"nested R-hat: superchain must be {n_chains} integer labels (one per chain), "
            f"got shape {superchain.shape} of {superchain.dtype}"
        )
    labels, inverse, counts = np.unique(superchain, return_inverse=True, return_counts=True)
    k, m = len(labels), int(counts[0])
    if k < 2:
        raise BadInput("nested R-hat needs at least two superchains")
    if np.any(counts != m):
        raise BadInput(f"nested R-hat needs superchains of equal size; got sizes {counts.tolist()}")
    if m * n_draws < 2:
        raise BadInput("nested R-hat needs at least two chains or two draws per superchain")

    # (K, M, N, P): chains grouped by superchain, order within a group preserved.
    x = draws[np.argsort(inverse, kind="stable")].reshape(k, m, n_draws, -1)
    chain_mean = x.mean(axis=2)  # (K, M, P)
    superchain_mean = chain_mean.mean(axis=1)  # (K, P)
    zeros = np.zeros_like(superchain_mean)
    within_chain = x.var(axis=2, ddof=1).mean(axis=1) if n_draws > 1 else zeros  # W̃k
    between_chain = chain_mean.var(axis=1, ddof=1) if m > 1 else zeros  # B̃k
    b_nu = superchain_mean.var(axis=0, ddof=1)  # B̂ν, (P,)
    w_nu = (between_chain + within_chain).mean(axis=0)  # Ŵν, (P,)
    ratio = np.full_like(b_nu, np.inf)
    np.divide(b_nu, w_nu, out=ratio, where=w_nu > 0)
    return np.sqrt(1.0 + ratio)


def nested_rhat(draws: np.ndarray, superchain: np.ndarray) -> float:
    """Nested R-hat of one parameter.

    Parameters
    ----------
    draws : numpy.ndarray, shape (chains, draws)
        Draws of one parameter.
    superchain : numpy.ndarray of int, shape (chains,)
        Superchain label of each chain (see :func:`nested_rhat_params`).

    Returns
    -------
    float

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> x = rng.normal(size=(64, 200))
    >>> round(nested_rhat(x, np.repeat(np.arange(4), 16)), 2)
    1.0
    """
    draws = np.asarray(draws, dtype=float)
    if draws.ndim != 2:
        raise BadInput(f"nested R-hat: draws must be (chains, draws), got shape {draws.shape}")
    return float(nested_rhat_params(draws[..., None], superchain)[0])


def _as_chain_draw(draws: np.ndarray, what: str) -> np.ndarray:
    draws = _finite(draws, what)
    if draws.ndim not in (2, 3):
        raise BadInput(
            f"{what}: draws must be (chain, draw) or (chain, draw, P), got {draws.shape}"
        )
    return draws


def ess_bulk(draws: np.ndarray) -> np.ndarray | float:
    """Bulk effective sample size (rank-normalised, all chains pooled; Vehtari et al. 2021).

    Parameters
    ----------
    draws : numpy.ndarray, shape (chain, draw) or (chain, draw, P)

    Returns
    -------
    float or numpy.ndarray of shape (P,)
        NaN where arviz-stats cannot estimate it (fewer than 4 draws, constant draws).
    """
    import arviz_stats

    draws = _as_chain_draw(draws, "bulk ESS")
    out = arviz_stats.ess(draws, method="bulk", chain_axis=0, draw_axis=1)
    return float(out) if draws.ndim == 2 else np.asarray(out, dtype=float)


def ess_tail(draws: np.ndarray) -> np.ndarray | float:
    """Tail effective sample size: the smaller ESS of the 5 % and 95 % quantiles.

    Parameters
    ----------
    draws : numpy.ndarray, shape (chain, draw) or (chain, draw, P)

    Returns
    -------
    float or numpy.ndarray of shape (P,)
    """
    import arviz_stats

    draws = _as_chain_draw(draws, "tail ESS")
    out = arviz_stats.ess(draws, method="tail", prob=TAIL_PROB, chain_axis=0, draw_axis=1)
    return float(out) if draws.ndim == 2 else np.asarray(out, dtype=float)


def rhat(draws: np.ndarray) -> np.ndarray | float:
    """Rank-normalised split R-hat (Vehtari et al. 2021) from arviz-stats.

    Parameters
    ----------
    draws : numpy.ndarray, shape (chain, draw) or (chain, draw, P)

    Returns
    -------
    float or numpy.ndarray of shape (P,)
    """
    import arviz_stats

    draws = _as_chain_draw(draws, "R-hat")
    out = arviz_stats.rhat(draws, method="rank", chain_axis=0, draw_axis=1)
    return float(out) if draws.ndim == 2 else np.asarray(out, dtype=float)


def integrated_time(x: np.ndarray) -> np.ndarray:
    """Integrated autocorrelation time per parameter, in steps.

    A thin wrapper of ``emcee.autocorr.integrated_time(x, quiet=True)``: the autocorrelation
    function is averaged over walkers. emcee's "chain shorter than 50 τ" notice goes through
    ``logging`` and is muted here, because callers report N/τ themselves. A parameter on which
    some walker never moved (or a chain of fewer than two steps) gets ``inf``: a stuck walker
    means the chain has not mixed, whatever the others do.

    Parameters
    ----------
    x : numpy.ndarray, shape (steps, walkers, P)

    Returns
    -------
    numpy.ndarray, shape (P,)
    """
    import emcee

    x = _finite(x, "autocorrelation time")
    if x.ndim != 3:
        raise BadInput(f"autocorrelation time: x must be (steps, walkers, P), got {x.shape}")
    tau = np.full(x.shape[2], np.inf)
    if x.shape[0] < 2:
        return tau
    # A walker that never moves has an undefined autocorrelation (emcee would divide 0 by 0).
    varying = np.all(np.ptp(x, axis=0) > 0, axis=0)
    if varying.any():
        log = logging.getLogger("emcee.autocorr")
        level = log.level
        log.setLevel(logging.ERROR)  # mute the "shorter than 50 tau" warning (reported as N/tau)
        try:
            tau[varying] = emcee.autocorr.integrated_time(x[:, :, varying], quiet=True)
        finally:
            log.setLevel(level)
    return tau


def convergence(
    draws: np.ndarray,
    superchain: np.ndarray,
    names: Sequence[str],
    *,
    tau: np.ndarray | None = None,
    steps_per_draw: int = 1,
    min_ess: float = 400.0,
    max_nested_rhat: float = 1.01,
) -> dict:
    """All diagnostics of a set of chains, and the convergence verdict.

    Converged means: nested R-hat <= ``max_nested_rhat`` and bulk ESS (all chains pooled)
    >= ``min_ess`` for every parameter (DESIGN §6). Plain R-hat, tail ESS, τ and N/τ are
    reported beside them.

    Parameters
    ----------
    draws : numpy.ndarray, shape (chains, draws, P)
        Post burn-in (possibly thinned) draws.
    superchain : numpy.ndarray of int, shape (chains,)
        Superchain label of each chain.
    names : sequence of str
        The P parameter names.
    tau : numpy.ndarray, shape (P,), optional
        Autocorrelation time in steps, if the caller measured it on the unthinned chain;
        otherwise it is estimated from ``draws`` (then in draws, times ``steps_per_draw``).
    steps_per_draw : int, default 1
        The thinning of ``draws``: N/τ is ``draws.shape[1] * steps_per_draw / tau``.
    min_ess, max_nested_rhat : float
        The convergence thresholds.

    Returns
    -------
    dict
        ``parameters`` -> name -> ``{nested_rhat, rhat, ess_bulk, ess_tail, tau, n_over_tau}``;
        ``converged`` (bool); ``max_nested_rhat``, ``min_ess_bulk`` (the worst values);
        ``thresholds``; ``n_chains``, ``n_draws``, ``n_superchains``.
    """
    draws = _finite(draws, "convergence")
    names = tuple(names)
    if draws.ndim != 3 or draws.shape[2] != len(names):
        raise BadInput(
            f"convergence: draws must be (chains, draws, {len(names)}), got {draws.shape}"
        )
    n_chains, n_draws, _ = draws.shape
    nrh = nested_rhat_params(draws, superchain)
    rh = np.atleast_1d(rhat(draws))
    eb = np.atleast_1d(ess_bulk(draws))
    et = np.atleast_1d(ess_tail(draws))
    if tau is None:
        tau = integrated_time(np.swapaxes(draws, 0, 1)) * steps_per_draw
    tau = np.asarray(tau, dtype=float)
    n_over_tau = n_draws * steps_per_draw / tau
    params = {
        name: {
            "nested_rhat": float(nrh[i]),
            "rhat": float(rh[i]),
            "ess_bulk": float(eb[i]),
            "ess_tail": float(et[i]),
            "tau": float(tau[i]),
            "n_over_tau": float(n_over_tau[i]),
        }
        for i, name in enumerate(names)
    }
    # NaN compares False, so an ESS arviz could not estimate never passes.
    ok = bool(np.all(nrh <= max_nested_rhat) and np.all(eb >= min_ess))
    return {
        "parameters": params,
        "converged": ok,
        "max_nested_rhat": float(np.max(nrh)),
        "min_ess_bulk": float(np.min(eb)) if not np.isnan(eb).any() else float("nan"),
        "thresholds": {"max_nested_rhat": float(max_nested_rhat), "min_ess": float(min_ess)},
        "n_chains": int(n_chains),
        "n_draws": int(n_draws),
        "n_superchains": int(len(np.unique(superchain))),
    }
