"""Microfacet normal distributions and Smith masking-shadowing (DESIGN §2.2).

References: Walter, Marschner, Li, Torrance, "Microfacet models for refraction through rough
surfaces" (EGSR 2007); Heitz, "Understanding the masking-shadowing function in
microfacet-based BRDFs" (JCGT 3(2), 2014).

Every function broadcasts over its arguments (``alpha`` may be an array). Directions at or
below the horizon (cos θ <= 0) get ``D = 0`` and ``Λ = inf`` (so ``G = 0``); nothing returns
NaN for finite input with ``alpha > 0``.
"""

from collections.abc import Callable

import numpy as np
from numpy.typing import ArrayLike
from scipy.special import erfc, erfcx

__all__ = [
    "MASKINGS",
    "NDFS",
    "beckmann_d",
    "beckmann_lambda",
    "ggx_d",
    "ggx_lambda",
    "smith_g",
    "smith_g1",
]

#: Below this cosine a direction is treated as grazing when forming tan θ (avoids overflow;
#: every quantity computed from it has already reached its limit there).
_COS_FLOOR = 1e-100


def _cos_sin(cos_theta: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """``(cos, sin)`` of a polar angle from its cosine, cos clipped to [_COS_FLOOR, 1]."""
    c = np.clip(np.asarray(cos_theta, dtype=float), _COS_FLOOR, 1.0)
    s = np.sqrt((1.0 - c) * (1.0 + c))
    return c, s


def ggx_d(cos_h: ArrayLike, alpha: ArrayLike) -> np.ndarray:
    """GGX (Trowbridge-Reitz) normal distribution.

    ``D = α² / (π ((α² − 1) cos²θh + 1)²)``, computed as ``α² / (π (sin²θh + α² cos²θh)²)``
    to avoid cancellation for small α near θh = 0.

    Parameters
    ----------
    cos_h : array_like
        cos θh of the microfacet normal.
    alpha : array_like
        Roughness, > 0.

    Returns
    -------
    numpy.ndarray
        D in 1/sr (normalised so that ∫ D cos θh dω = 1); 0 where ``cos_h <= 0``.
    """
    cos_h = np.asarray(cos_h, dtype=float)
    a2 = np.asarray(alpha, dtype=float) ** 2
    c = np.clip(cos_h, 0.0, 1.0)
    s2 = (1.0 - c) * (1.0 + c)
    denom = s2 + a2 * c * c
    d = a2 / (np.pi * denom * denom)
    return np.where(cos_h > 0.0, d, 0.0)


def ggx_lambda(cos_theta: ArrayLike, alpha: ArrayLike) -> np.ndarray:
    """Smith Λ of GGX: ``(−1 + sqrt(1 + a²)) / 2`` with ``a = α tan θ``.

    For ``a < 1`` the algebraically equal ``a² / (2 (1 + sqrt(1 + a²)))`` avoids cancellation.

    Parameters
    ----------
    cos_theta : array_like
        cos θ of the direction (view or light).
    alpha : array_like
        Roughness, > 0.

    Returns
    -------
    numpy.ndarray
        Λ >= 0; ``inf`` where ``cos_theta <= 0``.
    """
    cos_theta = np.asarray(cos_theta, dtype=float)
    c, s = _cos_sin(cos_theta)
    a = np.asarray(alpha, dtype=float) * s / c
    a_lo = np.minimum(a, 1.0)
    lam_lo = a_lo * a_lo / (2.0 * (1.0 + np.hypot(1.0, a_lo)))
    lam_hi = 0.5 * (np.hypot(1.0, a) - 1.0)
    lam = np.where(a < 1.0, lam_lo, lam_hi)
    return np.where(cos_theta > 0.0, lam, np.inf)


def beckmann_d(cos_h: ArrayLike, alpha: ArrayLike) -> np.ndarray:
    """Beckmann normal distribution ``exp(−tan²θh/α²) / (π α² cos⁴θh)``.

    Evaluated as the exponential of its logarithm, so it underflows cleanly to 0 at grazing
    angles instead of forming 0/0.

    Parameters
    ----------
    cos_h : array_like
        cos θh of the microfacet normal.
    alpha : array_like
        Roughness, > 0 (rms slope α/√2 per axis).

    Returns
    -------
    numpy.ndarray
        D in 1/sr; 0 where ``cos_h <= 0``.
    """
    cos_h = np.asarray(cos_h, dtype=float)
    alpha = np.asarray(alpha, dtype=float)
    c, s = _cos_sin(cos_h)
    t = s / (c * alpha)  # tan θh / α
    log_d = -t * t - np.log(np.pi * alpha * alpha) - 4.0 * np.log(c)
    return np.where(cos_h > 0.0, np.exp(log_d), 0.0)


def beckmann_lambda(cos_theta: ArrayLike, alpha: ArrayLike) -> np.ndarray:
    """Smith Λ of Beckmann: ``(erf(a) − 1)/2 + exp(−a²)/(2 a sqrt(π))``, ``a = 1/(α tan θ)``.

    Written as ``exp(−a²) (1/(a sqrt(π)) − erfcx(a)) / 2`` (erfcx(a) = exp(a²) erfc(a)), which
    neither overflows nor loses the small result to cancellation for large a.

    Parameters
    ----------
    cos_theta : array_like
        cos θ of the direction.
    alpha : array_like
        Roughness, > 0.

    Returns
    -------
    numpy.ndarray
        Λ >= 0; 0 at normal incidence, ``inf`` where ``cos_theta <= 0``.
    """
    cos_theta = np.asarray(cos_theta, dtype=float)
    c, s = _cos_sin(cos_theta)
    alpha = np.asarray(alpha, dtype=float)
    normal = s <= 0.0
    s_safe = np.where(normal, 1.0, s)
    a = c / (alpha * s_safe)  # 1 / (α tan θ) > 0
    # Two algebraically equal forms; the erfcx one is accurate for large a, the erfc one for
    # small a (where 1/(a √π) and erfcx(a) are both large).
    a_lo = np.minimum(a, 1.0)
    lam_lo = 0.5 * (np.exp(-a_lo * a_lo) / (a_lo * np.sqrt(np.pi)) - erfc(a_lo))
    a_hi = np.maximum(a, 1.0)
    lam_hi = 0.5 * np.exp(-a_hi * a_hi) * (1.0 / (a_hi * np.sqrt(np.pi)) - erfcx(a_hi))
    lam = np.maximum(np.where(a < 1.0, lam_lo, lam_hi), 0.0)
    lam = np.where(normal, 0.0, lam)
    return np.where(cos_theta > 0.0, lam, np.inf)


NdfFn = Callable[..., np.ndarray]

#: name -> (D(cos_h, alpha), Λ(cos_theta, alpha)).
NDFS: dict[str, tuple[NdfFn, NdfFn]] = {
    "ggx": (ggx_d, ggx_lambda),
    "beckmann": (beckmann_d, beckmann_lambda),
}

#: Smith masking forms: name -> G(Λ_i, Λ_o).
MASKINGS: dict[str, Callable[[np.ndarray, np.ndarray], np.ndarray]] = {
    "height-correlated": lambda lam_i, lam_o: 1.0 / (1.0 + lam_i + lam_o),
    "separable": lambda lam_i, lam_o: 1.0 / ((1.0 + lam_i) * (1.0 + lam_o)),
}


def _lookup[T](registry: dict[str, T], name: str, what: str) -> T:
    try:
        return registry[name]
    except KeyError:
        raise ValueError(f"unknown {what} {name!r}; valid: {', '.join(registry)}") from None


def smith_g1(cos_theta: ArrayLike, alpha: ArrayLike, *, ndf: str = "ggx") -> np.ndarray:
    """Smith monodirectional masking ``G1 = 1 / (1 + Λ(θ))``.

    Parameters
    ----------
    cos_theta : array_like
        cos θ of the direction.
    alpha : array_like
        Roughness, > 0.
    ndf : {"ggx", "beckmann"}
        The microfacet distribution.

    Returns
    -------
    numpy.ndarray
        G1 in [0, 1]; 0 where ``cos_theta <= 0``.
    """
    _, lam = _lookup(NDFS, ndf, "NDF")
    return 1.0 / (1.0 + lam(cos_theta, alpha))


def smith_g(
    cos_i: ArrayLike,
    cos_o: ArrayLike,
    alpha: ArrayLike,
    *,
    ndf: str = "ggx",
    masking: str = "height-correlated",
) -> np.ndarray:
    """Smith masking-shadowing of a pair of directions.

    ``"height-correlated"``: ``G = 1 / (1 + Λ(θi) + Λ(θo))`` (the default);
    ``"separable"``: ``G = G1(θi) G1(θo)`` (Mitsuba's rough conductor). The
    height-correlated form is never below the separable one.

    Parameters
    ----------
    cos_i, cos_o : array_like
        cos θi and cos θo.
    alpha : array_like
        Roughness, > 0.
    ndf : {"ggx", "beckmann"}
        The microfacet distribution.
    masking : {"height-correlated", "separable"}
        The Smith form.

    Returns
    -------
    numpy.ndarray
        G in [0, 1]; 0 where either direction is at or below the horizon.
    """
    _, lam = _lookup(NDFS, ndf, "NDF")
    g = _lookup(MASKINGS, masking, "masking")
    return g(lam(cos_i, alpha), lam(cos_o, alpha))
