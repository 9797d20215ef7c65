"""Pareto-smoothed importance-sampling LOO, vectorised over observations.

The same estimator as ``arviz_stats.loo`` (Vehtari, Gelman & Gabry 2017; Vehtari, Simpson,
Gelman, Yao & Gabry 2024, "Pareto smoothed importance sampling"; the generalised Pareto fit of
Zhang & Stephens 2009 with the weakly informative prior on k), computed for all observations
at once. arviz-stats loops over observations in Python, which takes about a minute for the
20,000 cells x channels of one MERL fit; this takes well under a second.
"""

from dataclasses import dataclass

import numpy as np

__all__ = ["LooResult", "gpd_fit", "psis_loo"]


@dataclass(frozen=True)
class LooResult:
    """PSIS-LOO of one model.

    Attributes
    ----------
    elpd, se, p_loo : float
        Expected log pointwise predictive density, its standard error, effective parameters.
    elpd_i : numpy.ndarray
        (n,) pointwise ELPD.
    pareto_k : numpy.ndarray
        (n,) shape parameters of the smoothed tails.
    good_k : float
        Sample-size-dependent reliability threshold ``min(1 - 1/log10(S), 0.7)``.
    n_samples : int
        Draws S.
    """

    elpd: float
    se: float
    p_loo: float
    elpd_i: np.ndarray
    pareto_k: np.ndarray
    good_k: float
    n_samples: int


def gpd_fit(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Generalised Pareto fit of Zhang & Stephens (2009), per row of sorted exceedances.

    Parameters
    ----------
    x : numpy.ndarray
        (n, M) exceedances over the threshold, each row sorted ascending, positive.

    Returns
    -------
    k, sigma : numpy.ndarray
        (n,) shape (with the weakly informative prior of Vehtari et al.) and scale.
    """
    n_obs, m_tail = x.shape
    prior = 3.0
    m_est = 30 + int(np.sqrt(m_tail))
    quartile = x[:, int(m_tail / 4 + 0.5) - 1]
    bs = 1.0 - np.sqrt(m_est / (np.arange(1, m_est + 1) - 0.5))
    bs = bs[None, :] / (prior * quartile[:, None]) + 1.0 / x[:, -1:]
    # ks[i, j] = mean over the tail of log1p(-bs[i, j] * x[i])
    ks = np.mean(np.log1p(-bs[:, :, None] * x[:, None, :]), axis=2)
    log_lik = m_tail * (np.log(-bs / ks) - ks - 1.0)
    weights = 1.0 / np.sum(np.exp(log_lik[:, None, :] - log_lik[:, :, None]), axis=2)
    b = np.sum(bs * weights, axis=1)
    k = np.mean(np.log1p(-b[:, None] * x), axis=1)
    sigma = -k / b
    a = 10.0
    k = k * m_tail / (m_tail + a) + a * 0.5 / (m_tail + a)
    return k, sigma


def psis_loo(log_lik: np.ndarray, reff: float = 1.0) -> LooResult:
    """PSIS-LOO from pointwise log-likelihoods.

    Parameters
    ----------
    log_lik : numpy.ndarray
        (S, n) log-likelihood of each observation at S posterior draws.
    reff : float
        Relative efficiency of the draws (ESS / S), which sets the tail length.

    Returns
    -------
    LooResult
    """
    from scipy.special import logsumexp

    ll = np.asarray(log_lik, dtype=float)
    n_s, n = ll.shape
    # Tail length as arviz-stats 1.x chooses it.
    tail = int(np.floor(3.0 * np.sqrt(n_s / reff) if n_s * reff > 225 else n_s / 5))
    lw = -ll.T  # (n, S) log importance ratios
    lw = lw - lw.max(axis=1, keepdims=True)
    order = np.argsort(lw, axis=1)
    lw_sorted = np.take_along_axis(lw, order, axis=1)
    cutoff = np.maximum(lw_sorted[:, -tail - 1], np.log(np.finfo(float).tiny))
    exceed = np.exp(lw_sorted[:, -tail:]) - np.exp(cutoff)[:, None]
    # Ties (float32 log-likelihoods) give zero exceedances, which the fit handles; a tail
    # whose quartile or maximum is zero has no shape to fit (k = inf, weights left raw).
    k = np.full(n, np.inf)
    ok = (exceed[:, -1] > 0.0) & (exceed[:, int(tail / 4 + 0.5) - 1] > 0.0)
    if ok.any():
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            k_ok, sigma = gpd_fit(exceed[ok])
            p = (np.arange(tail) + 0.5) / tail
            q = sigma[:, None] * np.expm1(-k_ok[:, None] * np.log1p(-p[None, :])) / k_ok[:, None]
            smoothed = np.log(q + np.exp(cutoff[ok])[:, None])
        finite = np.isfinite(k_ok) & np.all(np.isfinite(smoothed), axis=1)
        rows = np.flatnonzero(ok)[finite]
        k[rows] = k_ok[finite]
        lw_sorted[rows, -tail:] = smoothed[finite]
    lw_sorted = np.minimum(lw_sorted, 0.0)
    lw_new = np.empty_like(lw)
    np.put_along_axis(lw_new, order, lw_sorted, axis=1)
    lw_new -= logsumexp(lw_new, axis=1, keepdims=True)
    elpd_i = logsumexp(lw_new + ll.T, axis=1)
    lppd_i = logsumexp(ll.T, axis=1) - np.log(n_s)
    elpd = float(elpd_i.sum())
    return LooResult(
        elpd=elpd,
        se=float(np.sqrt(n * np.var(elpd_i, ddof=1))) if n > 1 else 0.0,
        p_loo=float(lppd_i.sum() - elpd),
        elpd_i=elpd_i,
        pareto_k=k,
        good_k=float(min(1.0 - 1.0 / np.log10(n_s), 0.7)),
        n_samples=n_s,
    )
