"""The compiled (numba) kernel of the dominance prior's sum (DESIGN §6), for ``posterior``.

Importing this module imports numba, so :class:`~bayesbrdf.posterior.DominanceTerm` imports it
only when the term is first evaluated. The kernel lives at module level, with its helpers as
globals, so that numba's on-disk cache finds it again in the next process: as a closure over
numba functions, it got a new cache key (and a compilation: 19–27 s at load 3) in every process.

The numpy form it must equal is :meth:`bayesbrdf.posterior.log_posterior.DominanceTerm.reference`.
"""

import numba
import numpy as np

from bayesbrdf.evaluation.kernels import exp_, log_

__all__ = ["dominance_sum"]

#: Pairs per group: each transcendental runs as one loop over a group's pairs × walkers.
_GROUP = 32
#: Blocks of pairs that run in parallel, each with its own partial sums.
_BLOCKS = 8


@numba.njit(parallel=True, cache=True, fastmath=True, error_model="numpy")
def dominance_sum(log_rho_t, hp, hi, hv, dp, di, dv, t_h, t_d, t_norm, prior, n_s, inv2s2, pi_min):
    """Per walker, ``Σ_i log(π_i q_i + (1 − π_i)(1 − q_i))`` over the valid pairs i.

    Pairs are split into blocks that run in parallel, each accumulating its own partial sums.
    Within a block, pairs go in groups of 32: for each pair the stencil rows are read as
    contiguous rows of walkers and the exponent of q is written to a buffer; then ``exp``, q
    and the agreement, and ``log`` each run as one long loop over the group's pairs × walkers,
    because LLVM vectorises a loop with one transcendental but not one with two (as in
    :mod:`bayesbrdf.evaluation.kernels`, whose vectorisable exp and log these are). ``fastmath``
    reassociates the sums (differences from the numpy form are ~1e-15 relative).

    Parameters
    ----------
    log_rho_t : numpy.ndarray
        (points · channels, W) ``log(ρ̄ + ε)``, C order.
    hp, hi, hv, dp, di, dv : numpy.ndarray
        CSR ``indptr``, ``indices``, ``data`` of the θh and θd derivative stencils (pairs ×
        points · channels).
    t_h, t_d, t_norm : numpy.ndarray
        (pairs,) the direction ``t`` of N at each pair and its norm.
    prior, n_s, inv2s2 : numpy.ndarray
        (pairs,) π, the data's N_S and ``1 / (2 σ²)``.
    pi_min : float
        q is clipped to ``[pi_min, 1 − pi_min]``.

    Returns
    -------
    numpy.ndarray
        (W,) the sum per walker.
    """
    n_w, n = log_rho_t.shape[1], prior.shape[0]
    partial = np.zeros((_BLOCKS, n_w))
    for blk in numba.prange(_BLOCKS):
        g_h = np.empty(n_w)
        g_d = np.empty(n_w)
        z = np.empty(_GROUP * n_w)
        acc = partial[blk]
        stop = (blk + 1) * n // _BLOCKS
        for start in range(blk * n // _BLOCKS, stop, _GROUP):
            m = min(_GROUP, stop - start)
            for r in range(m):  # the exponent of q = 1 / (1 + exp(b N − a)), per walker
                i = start + r
                g_h[:] = 0.0
                g_d[:] = 0.0
                for j in range(hp[i], hp[i + 1]):
                    v, row = hv[j], log_rho_t[hi[j]]
                    for w in range(n_w):
                        g_h[w] += v * row[w]
                for j in range(dp[i], dp[i + 1]):
                    v, row = dv[j], log_rho_t[di[j]]
                    for w in range(n_w):
                        g_d[w] += v * row[w]
                a = n_s[i] * n_s[i] * inv2s2[i]
                b = 2.0 * n_s[i] * inv2s2[i]
                th, td, tn = t_h[i], t_d[i], t_norm[i]
                k = r * n_w
                for w in range(n_w):
                    gh, gd = g_h[w], g_d[w]
                    den = np.sqrt(gh * gh + gd * gd) * tn
                    pos = den > 0.0  # N = 0 where the gradient (or t) vanishes
                    big_n = (gh * th + gd * td) / (den if pos else 1.0)
                    big_n = min(1.0, max(-1.0, big_n if pos else 0.0))
                    z[k + w] = b * big_n - a
            size = m * n_w
            for k in range(size):
                z[k] = exp_(z[k])
            for r in range(m):
                p = prior[start + r]
                k = r * n_w
                for w in range(n_w):
                    q = min(1.0 - pi_min, max(pi_min, 1.0 / (1.0 + z[k + w])))
                    z[k + w] = p * q + (1.0 - p) * (1.0 - q)
            for k in range(size):
                z[k] = log_(z[k])
            for r in range(m):
                k = r * n_w
                for w in range(n_w):
                    acc[w] += z[k + w]
    return partial.sum(axis=0)
