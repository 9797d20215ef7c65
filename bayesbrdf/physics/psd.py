"""Surface power spectral densities (DESIGN §2.4).

Spatial frequencies ``f`` are in 1/µm and correlation lengths ``b`` in µm. All forms are
evaluated through ``log(1 + (b f)²)`` computed without overflow, so ``b f ≫ 1`` gives a clean
power-law tail (or 0 after underflow) and never inf or NaN.
"""

from typing import cast

import numpy as np
from numpy.typing import ArrayLike

from bayesbrdf.core.errors import BadInput

__all__ = [
    "PSDS",
    "k_correlation_amplitude",
    "log1p_square",
    "log_psd_2015",
    "psd_2015",
    "psd_k_correlation",
    "psd_low2012",
    "rms_height",
]


def log1p_square(x: ArrayLike) -> np.ndarray:
    """``log(1 + x²)`` without overflow: ``2 log|x| + log1p(1/x²)`` for ``|x| > 1``.

    Parameters
    ----------
    x : array_like

    Returns
    -------
    numpy.ndarray
        Finite for finite x.
    """
    ax = np.abs(np.asarray(x, dtype=float))
    small = np.minimum(ax, 1.0)
    big = np.maximum(ax, 1.0)
    return np.where(ax <= 1.0, np.log1p(small * small), 2.0 * np.log(big) + np.log1p(big**-2))


def log_psd_2015(f: ArrayLike, log_A: ArrayLike, b: ArrayLike, c: ArrayLike) -> np.ndarray:
    """Logarithm of :func:`psd_2015`: ``log A − (c + 1)/2 · log(1 + b² f²)``.

    Parameters
    ----------
    f : array_like
        Spatial frequency, 1/µm.
    log_A : array_like
        Natural log of the peak value S(0); ``-inf`` (a zero lobe) gives ``-inf``.
    b : array_like
        Correlation length, µm.
    c : array_like
        Exponent (> 0 for the 2015 form; no normalisation needed).

    Returns
    -------
    numpy.ndarray
    """
    c = np.asarray(c, dtype=float)
    return cast(
        np.ndarray,
        np.asarray(log_A, dtype=float)
        - 0.5 * (c + 1.0) * log1p_square(np.asarray(b, dtype=float) * np.asarray(f, dtype=float)),
    )


def psd_2015(f: ArrayLike, A: ArrayLike, b: ArrayLike, c: ArrayLike) -> np.ndarray:
    """The 2015 paper's lobe ``A (1 + b² f²)^(−(c + 1)/2)`` (K-correlation shape, free peak A).

    Parameters
    ----------
    f : array_like
        Spatial frequency, 1/µm.
    A : array_like
        Peak value S(0) (1/sr for the ``diffraction`` effects; µm⁴ for ``rayleigh-rice``), >= 0.
    b : array_like
        Correlation length, µm.
    c : array_like
        Exponent, > 0.

    Returns
    -------
    numpy.ndarray
        >= 0; exactly 0 where A = 0.
    """
    shape = (
        -0.5
        * (np.asarray(c, dtype=float) + 1.0)
        * log1p_square(np.asarray(b, dtype=float) * np.asarray(f, dtype=float))
    )
    return cast(np.ndarray, np.asarray(A, dtype=float) * np.exp(shape))


def k_correlation_amplitude(sigma2: ArrayLike, b: ArrayLike, c: ArrayLike) -> np.ndarray:
    """Peak value ``S(0) = σ² b² (c − 1) / (2π)`` of the normalised K-correlation PSD.

    Parameters
    ----------
    sigma2 : array_like
        Mean-square height σ², µm².
    b : array_like
        Correlation length, µm.
    c : array_like
        Exponent, > 1.

    Returns
    -------
    numpy.ndarray
        In µm⁴.
    """
    c = np.asarray(c, dtype=float)
    if np.any(c <= 1.0):
        raise BadInput(f"K-correlation PSD needs psd_c > 1 to be normalisable, got {c.tolist()}")
    b = np.asarray(b, dtype=float)
    return cast(np.ndarray, np.asarray(sigma2, dtype=float) * b * b * (c - 1.0) / (2.0 * np.pi))


def psd_k_correlation(f: ArrayLike, sigma2: ArrayLike, b: ArrayLike, c: ArrayLike) -> np.ndarray:
    """K-correlation ("ABC") PSD normalised so that ∫ S d²f = σ² (2017 paper, eq. 16).

    ``S(f) = σ² b² (c − 1)/(2π) · (1 + b² f²)^(−(c + 1)/2)``.

    Parameters
    ----------
    f : array_like
        Spatial frequency, 1/µm.
    sigma2 : array_like
        Mean-square height σ², µm².
    b : array_like
        Correlation length, µm.
    c : array_like
        Exponent, > 1 (the integral diverges otherwise).

    Returns
    -------
    numpy.ndarray
        In µm⁴.

    Raises
    ------
    BadInput
        If any c <= 1.
    """
    return psd_2015(f, k_correlation_amplitude(sigma2, b, c), b, c)


def rms_height(psd_A: ArrayLike, psd_b: ArrayLike, psd_c: ArrayLike) -> np.ndarray:
    """The rms height ``σ = sqrt(2π psd_A / (psd_b² (psd_c − 1)))`` in µm (DESIGN §2.5).

    The inverse of :func:`k_correlation_amplitude`: the derived quantity of ``rayleigh-rice``
    fits (psd_A in µm⁴, psd_b in µm, psd_c > 1).
    """
    c = np.asarray(psd_c, dtype=float)
    if np.any(c <= 1.0):
        raise BadInput(f"rms height needs psd_c > 1, got {c.tolist()}")
    b = np.asarray(psd_b, dtype=float)
    return cast(
        np.ndarray, np.sqrt(2.0 * np.pi * np.asarray(psd_A, dtype=float) / (b * b * (c - 1.0)))
    )


def psd_low2012(x: ArrayLike, A: ArrayLike, B: ArrayLike, C: ArrayLike) -> np.ndarray:
    """Löw et al. (2012) ABC lobe ``A (1 + B x²)^(−C)``.

    λ is folded into B and C is the whole exponent, so its parameters are not those of
    :func:`psd_2015` (``B = b²/λ²``, ``C = (c + 1)/2``).

    Parameters
    ----------
    x : array_like
        The lobe's coordinate (e.g. ``1 − cos θh`` or ``2 sin θh cos θd``, as fitted).
    A : array_like
        Peak value.
    B : array_like
        >= 0.
    C : array_like
        Exponent.

    Returns
    -------
    numpy.ndarray
    """
    root_b = np.sqrt(np.asarray(B, dtype=float))
    shape = -np.asarray(C, dtype=float) * log1p_square(root_b * np.asarray(x, dtype=float))
    return cast(np.ndarray, np.asarray(A, dtype=float) * np.exp(shape))


#: name -> the lobe shape with a free peak value: ``S(f, A, b, c)``.
PSDS = {"k-correlation": psd_2015}
