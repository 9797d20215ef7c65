"""The per-cell prior π that diffraction shapes a cell, from N (DESIGN §5).

:func:`ratio_prior` is the likelihood ratio of N under "diffraction" (N ≈ 0) and "specular"
(N ≈ N_S) with the noise σ_N; :func:`threshold_prior` is the 2015 paper's hard rule |N| < τ.
"""

import numpy as np

__all__ = ["DEFAULT_PI_MIN", "PRIORS", "ratio_prior", "threshold_prior"]

_TINY = 1e-12  # floor of the noise sd

DEFAULT_PI_MIN = 1e-3
PRIORS = ("ratio", "threshold")


def ratio_prior(N, N_S, sigma, *, pi_min: float = DEFAULT_PI_MIN) -> np.ndarray:
    """Prior that a cell's shape is diffraction's, from the likelihood ratio of DESIGN §5.

    Under diffraction ``N ~ Normal(0, σ²)``, under the specular lobe ``N ~ Normal(N_S, σ²)``,
    base rate ½: ``logit π = N_S (N_S − 2N) / (2σ²)``. So π = ½ where ``N_S = 0``, the
    boundary is ``N = N_S / 2``, and π is clipped to ``[pi_min, 1 − pi_min]``. Use the same
    function, with the data's ``N_S`` and σ, for a model's own answer q(θ).

    Parameters
    ----------
    N, N_S, sigma : array_like
        The statistic, the specular reference and the total sd ``sqrt(σ_N² + τ²)``
        (broadcast together; σ is floored at 1e-12).
    pi_min : float
        Clipping bound, in [0, 0.5).

    Returns
    -------
    numpy.ndarray
        π in ``[pi_min, 1 − pi_min]``.
    """
    n, n_s = np.asarray(N, dtype=float), np.asarray(N_S, dtype=float)
    s = np.maximum(np.asarray(sigma, dtype=float), _TINY)
    logit = n_s * (n_s - 2.0 * n) / (2.0 * s * s)
    pi = 0.5 * (1.0 + np.tanh(0.5 * logit))  # the logistic function, without overflow
    return np.clip(pi, pi_min, 1.0 - pi_min)


def threshold_prior(N, threshold: float, *, pi_min: float = DEFAULT_PI_MIN) -> np.ndarray:
    """The paper's hard rule: ``1 − pi_min`` where ``|N| < threshold``, ``pi_min`` elsewhere."""
    return np.where(np.abs(np.asarray(N, dtype=float)) < threshold, 1.0 - pi_min, pi_min)
