"""A tabulated isotropic microfacet NDF and the Smith masking of any tabulated D (DESIGN §2.7).

Two things live here, both plain numpy/scipy (the readable oracle of the compiled kernel), in
the spirit of Dupuy et al.'s tabulated NDFs [2]_:

1. **D on a θh quadrature grid.** :class:`NdfQuadrature` is a composite Gauss-Legendre rule in
   ``u = sqrt(θh / (π/2))`` (64 panels of 8 nodes by default; the square root puts nodes where
   narrow peaks are). Any isotropic D given by its values at the nodes (GGX, Beckmann, a
   mixture, a spline) is normalised by that rule, ``Z = 2π ∫ D cos θh sin θh dθh``, and its
   Smith ``cos θ · Λ(θ)`` is a *linear* function of those values. Between nodes, D is the
   degree-7 interpolant of its panel (of log D for :meth:`TabulatedNdf.d`).

2. **The spline NDF.** :class:`SplineNdf`: ``log D(θh) = Σ_k c_k B_k(u) − log Z`` with clamped
   cubic B-splines on K uniform knots in u; ``c_0 = 0`` is pinned (a constant is removed by the
   normalisation). :meth:`SplineNdf.fit` fits coefficients to a given log D by least squares.

Smith Λ without cancellation. For an isotropic D normalised so that ``∫ D cos θh dω = 1``,
``∫ (ω·h) D dω_h = cos θ`` over the upper hemisphere of h, hence (Heitz 2014 [1]_, eq. 72 ff.)

    cos θ · Λ(θ) = ∫ max(0, ω·h) D dω_h − cos θ = ∫ max(0, −ω·h) D(h) dω_h,

the back-facing part of the projected area. With ``a = cos θ cos θh``, ``b = sin θ sin θh``
and ``ψ = arccos(a/b)``, its φ integral is ``∫₀^{2π} max(0, −a − b cos φ) dφ =
2 (sqrt(b² − a²) − a ψ)`` where ``b > a`` (``θ + θh > π/2``), else 0. The kernel of this
integral has a kink at ``θh = π/2 − θ``; the matrix of :func:`c_lambda_matrix` integrates it
against each panel's interpolating polynomials with 24 Gauss points from the kink on (product
integration), so the result is as accurate as the interpolation of D, not of the kernel.
Written this way, ``cos θ Λ`` is finite at the horizon (→ the projected area at 90°) and
exactly 0 at normal incidence.

Masking (as :mod:`bayesbrdf.physics.ndf`): ``G1 = cos θ / (cos θ + cΛ)``; height-correlated
``G/(4 ci co) = 1 / (4 (ci co + co cΛi + ci cΛo))``, separable
``G/(4 ci co) = 1 / (4 (ci + cΛi)(co + cΛo))`` (the A-forms, finite at the horizon).

References
----------
.. [1] E. Heitz, "Understanding the masking-shadowing function in microfacet-based BRDFs",
   JCGT 3(2), 2014.
.. [2] J. Dupuy, E. Heitz, J.-C. Iehl, P. Poulin, V. Ostromoukhov, "Extracting microfacet-based
   BRDF parameters from arbitrary materials with power iterations", EGSR 2015.
"""

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import lru_cache, partial

import numpy as np
from numpy.typing import ArrayLike

from bayesbrdf.core.errors import BadInput

__all__ = [
    "DEFAULT_KNOTS",
    "MIN_KNOTS",
    "NDF_START_ALPHAS",
    "NdfQuadrature",
    "SplineNdf",
    "TabulatedNdf",
    "c_lambda_matrix",
    "default_quadrature",
    "g_over_4cc",
    "ggx_equivalent_alpha",
    "spline_ndf",
    "tabulated_candidates",
    "tabulated_from_ggx",
]

#: Default number of spline coefficients K (c_0 pinned, K - 1 sampled).
DEFAULT_KNOTS = 10
#: Fewest coefficients a spline NDF may have (one cubic piece).
MIN_KNOTS = 4
_HALF_PI = 0.5 * math.pi
_SUB_POINTS = 24


@dataclass(frozen=True, eq=False)
class NdfQuadrature:
    """Composite Gauss-Legendre rule in ``u = sqrt(θh / (π/2))`` over θh ∈ [0, π/2].

    Attributes
    ----------
    n_panels, order : int
        Panels (uniform in u) and Gauss nodes per panel.
    u, theta_h : numpy.ndarray
        (N,) nodes, N = n_panels · order, increasing.
    weight : numpy.ndarray
        (N,) weights of ``∫₀^{π/2} f(θh) dθh ≈ Σ weight f(theta_h)`` (Jacobian π u included).
    norm_weight : numpy.ndarray
        (N,) ``2π weight cos θh sin θh``: ``Z = norm_weight @ D``.
    """

    n_panels: int
    order: int
    u: np.ndarray
    theta_h: np.ndarray
    weight: np.ndarray
    norm_weight: np.ndarray

    @property
    def size(self) -> int:
        """Number of nodes."""
        return int(self.u.size)


@lru_cache(maxsize=8)
def default_quadrature(n_panels: int = 64, order: int = 8) -> NdfQuadrature:
    """The θh rule (cached): ``n_panels`` uniform panels in u, ``order`` nodes each.

    With the defaults, ``∫ D cos θh dω`` of GGX is 1 within 1e-10 for α >= 0.005 (tested).
    """
    x, w = np.polynomial.legendre.leggauss(order)
    h = 1.0 / n_panels
    lo = np.arange(n_panels) * h
    u = (lo[:, None] + 0.5 * h * (x[None, :] + 1.0)).ravel()
    wu = np.tile(0.5 * h * w, n_panels)
    theta_h = _HALF_PI * u * u
    weight = wu * math.pi * u
    norm_weight = 2.0 * math.pi * weight * np.cos(theta_h) * np.sin(theta_h)
    return NdfQuadrature(n_panels, order, u, theta_h, weight, norm_weight)


def _lagrange(x_nodes: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Lagrange basis of ``x_nodes`` (n,) at ``x`` (...): shape ``x.shape + (n,)``."""
    n = x_nodes.size
    out = np.ones(x.shape + (n,))
    for j in range(n):
        for m in range(n):
            if m != j:
                out[..., j] *= (x - x_nodes[m]) / (x_nodes[j] - x_nodes[m])
    return out


def _backfacing_kernel(cos_t: np.ndarray, theta_h: np.ndarray) -> np.ndarray:
    """``2 (sqrt(b² − a²) − a ψ)``, the φ integral of ``max(0, −ω·h)``; 0 where b <= a.

    ``cos_t`` and ``theta_h`` broadcast. ``b² − a² = −cos(θ + θh) cos(θ − θh)`` is formed from
    the angles (no cancellation) and ``b sin ψ − a ψ = b (sin ψ − ψ cos ψ)`` uses its series
    for small ψ.
    """
    theta = np.arccos(np.clip(cos_t, 0.0, 1.0))
    a = np.cos(theta) * np.cos(theta_h)
    b = np.sin(theta) * np.sin(theta_h)
    d2 = -np.cos(theta + theta_h) * np.cos(theta - theta_h)
    d = np.sqrt(np.maximum(d2, 0.0))
    psi = np.arctan2(d, a)
    p2 = psi * psi
    series = psi * p2 * (1.0 / 3.0 - p2 * (1.0 / 30.0 - p2 * (1.0 / 840.0 - p2 / 45360.0)))
    with np.errstate(invalid="ignore"):
        direct = np.sin(psi) - psi * np.cos(psi)
    g = b * np.where(psi < 0.1, series, direct)
    return np.where(d2 > 0.0, 2.0 * g, 0.0)


def c_lambda_matrix(cos_theta: ArrayLike, quad: NdfQuadrature | None = None) -> np.ndarray:
    """Matrix L with ``cos θ Λ(θ) = L @ D_nodes`` for any normalised isotropic D.

    Parameters
    ----------
    cos_theta : array_like
        (n,) cos θ of the directions, in [0, 1] (clipped).
    quad : NdfQuadrature, optional
        The θh rule of ``D_nodes`` (default :func:`default_quadrature`).

    Returns
    -------
    numpy.ndarray
        (n, N). Row i integrates ``max(0, −ω_i·h) D(h)`` over h with D the panel-wise degree
        ``order − 1`` interpolant in u of its node values (module docstring).
    """
    quad = quad or default_quadrature()
    cos_t = np.clip(np.asarray(cos_theta, dtype=float).ravel(), 0.0, 1.0)
    n, p, order = cos_t.size, quad.n_panels, quad.order
    out = np.zeros((n, quad.size))
    x, w = np.polynomial.legendre.leggauss(_SUB_POINTS)
    theta = np.arccos(cos_t)
    # The back-facing region is θh ∈ [π/2 − θ, π/2]: u from u_star to 1.
    u_star = np.sqrt(np.clip((_HALF_PI - theta) / _HALF_PI, 0.0, 1.0))
    h = 1.0 / p
    for k in range(p):
        lo, hi = k * h, (k + 1) * h
        start = np.maximum(lo, u_star)
        rows = np.nonzero(start < hi)[0]
        if rows.size == 0:
            continue
        a = start[rows, None]
        half = 0.5 * (hi - a)
        us = a + half * (x[None, :] + 1.0)  # (r, M)
        ws = half * w[None, :]
        th = _HALF_PI * us * us
        kern = _backfacing_kernel(cos_t[rows, None], th) * np.sin(th) * math.pi * us * ws
        basis = _lagrange(quad.u[k * order : (k + 1) * order], us)  # (r, M, order)
        out[rows, k * order : (k + 1) * order] = np.einsum("rm,rmj->rj", kern, basis)
    return out


@lru_cache(maxsize=4)
def _dense_grid(n_grid: int, quad: NdfQuadrature) -> tuple[np.ndarray, np.ndarray]:
    """``(v, L)``: v uniform in sqrt(cos θ) on [0, 1] and :func:`c_lambda_matrix` there."""
    v = np.linspace(0.0, 1.0, n_grid)
    return v, c_lambda_matrix(v * v, quad)


def g_over_4cc(
    cos_i: ArrayLike, cos_o: ArrayLike, cl_i: ArrayLike, cl_o: ArrayLike, masking: str
) -> np.ndarray:
    """``G / (4 cos θi cos θo)`` from the cosines and ``cos θ Λ`` of both directions.

    Parameters
    ----------
    cos_i, cos_o : array_like
        Cosines (> 0 where the value is wanted).
    cl_i, cl_o : array_like
        ``cos θ Λ(θ)`` of each direction (>= 0).
    masking : {"height-correlated", "separable"}

    Returns
    -------
    numpy.ndarray
        ``1 / (4 (ci co + co cΛi + ci cΛo))`` or ``1 / (4 (ci + cΛi)(co + cΛo))``; 0 where a
        cosine is <= 0.
    """
    ci, co = np.asarray(cos_i, dtype=float), np.asarray(cos_o, dtype=float)
    li, lo = np.asarray(cl_i, dtype=float), np.asarray(cl_o, dtype=float)
    if masking == "height-correlated":
        den = 4.0 * (ci * co + co * li + ci * lo)
    elif masking == "separable":
        den = 4.0 * (ci + li) * (co + lo)
    else:
        raise ValueError(f"unknown masking {masking!r}")
    up = (ci > 0.0) & (co > 0.0) & (den > 0.0)
    return np.where(up, 1.0 / np.where(up, den, 1.0), 0.0)


class TabulatedNdf:
    """An isotropic NDF given by its log values at the nodes of a θh rule, normalised there.

    Parameters
    ----------
    log_d : array_like
        (N,) log D (unnormalised; ``-inf`` allowed) at ``quad.theta_h``.
    quad : NdfQuadrature, optional
        Default :func:`default_quadrature`.
    normalise : bool, default True
        Divide by ``Z = quad.norm_weight @ D`` (set False to keep a D that is already
        normalised exactly, e.g. GGX).

    Examples
    --------
    >>> import numpy as np
    >>> from bayesbrdf.physics.ndf import ggx_d, ggx_lambda
    >>> q = default_quadrature()
    >>> tab = TabulatedNdf(np.log(ggx_d(np.cos(q.theta_h), 0.2)), q)
    >>> c = np.array([0.3])
    >>> bool(np.allclose(tab.lam(c, exact=True), ggx_lambda(c, 0.2), rtol=1e-6))
    True
    """

    def __init__(
        self, log_d: ArrayLike, quad: NdfQuadrature | None = None, *, normalise: bool = True
    ):
        self.quad = quad or default_quadrature()
        log_d = np.asarray(log_d, dtype=float)
        if log_d.shape != (self.quad.size,):
            raise ValueError(f"log_d must have {self.quad.size} values, got {log_d.shape}")
        if np.any(np.isnan(log_d)) or np.any(log_d == np.inf):
            raise ValueError("log_d must be finite or -inf")
        top = float(np.max(log_d))
        if not math.isfinite(top):
            raise ValueError("log_d is -inf everywhere")
        scaled = np.exp(log_d - top)
        log_z = top + math.log(float(self.quad.norm_weight @ scaled)) if normalise else 0.0
        self.log_d_nodes = log_d - log_z
        self.d_nodes = np.exp(self.log_d_nodes)

    @classmethod
    def from_function(
        cls,
        d_fn: Callable[[np.ndarray], ArrayLike],
        quad: NdfQuadrature | None = None,
        *,
        normalise: bool = True,
    ) -> "TabulatedNdf":
        """Tabulate ``d_fn(cos θh)`` (an NDF in 1/sr) at the nodes of ``quad``."""
        quad = quad or default_quadrature()
        with np.errstate(divide="ignore"):
            log_d = np.log(np.asarray(d_fn(np.cos(quad.theta_h)), dtype=float))
        return cls(log_d, quad, normalise=normalise)

    def normalisation(self) -> float:
        """``∫ D(h) (n·h) dω_h`` by the rule (1 up to rounding once normalised)."""
        return float(self.quad.norm_weight @ self.d_nodes)

    def log_d(self, cos_h: ArrayLike) -> np.ndarray:
        """Log D at ``cos_h``: the panel interpolant of log D in u; ``-inf`` where cos_h <= 0."""
        cos_h = np.asarray(cos_h, dtype=float)
        th = np.arccos(np.clip(cos_h, 0.0, 1.0))
        u = np.sqrt(th / _HALF_PI)
        q = self.quad
        k = np.clip((u * q.n_panels).astype(int), 0, q.n_panels - 1)
        out = np.empty(u.shape)
        for p in np.unique(k):
            sel = k == p
            nodes = slice(p * q.order, (p + 1) * q.order)
            vals = self.log_d_nodes[nodes]
            if np.all(np.isfinite(vals)):
                out[sel] = _lagrange(q.u[nodes], u[sel]) @ vals
            else:  # an underflowed panel: interpolate D itself
                with np.errstate(divide="ignore"):
                    out[sel] = np.log(np.maximum(_lagrange(q.u[nodes], u[sel]) @ np.exp(vals), 0))
        return np.where(cos_h > 0.0, out, -np.inf)

    def d(self, cos_h: ArrayLike) -> np.ndarray:
        """D (1/sr) at ``cos_h``; 0 where ``cos_h <= 0``."""
        return np.exp(self.log_d(cos_h))

    def c_lambda(self, cos_theta: ArrayLike, *, exact: bool = False) -> np.ndarray:
        """``cos θ Λ(θ)``, finite on [0, 1]: 0 at normal incidence, the projected area at 90°.

        ``exact=True`` integrates at the given cosines (:func:`c_lambda_matrix`); otherwise a
        cubic interpolant of the exact values on 2049 points uniform in sqrt(cos θ) (relative
        error below 1e-7 for the NDFs of the tests), fast for millions of directions.
        """
        c = np.clip(np.asarray(cos_theta, dtype=float), 0.0, 1.0)
        if exact:
            return (c_lambda_matrix(c.ravel(), self.quad) @ self.d_nodes).reshape(c.shape)
        from scipy.interpolate import CubicSpline

        v, mat = _dense_grid(2049, self.quad)
        spline = CubicSpline(v, mat @ self.d_nodes)
        return np.asarray(np.maximum(spline(np.sqrt(c)), 0.0))

    def lam(self, cos_theta: ArrayLike, *, exact: bool = False) -> np.ndarray:
        """Smith Λ(θ); ``inf`` where ``cos θ <= 0``."""
        c = np.asarray(cos_theta, dtype=float)
        cl = self.c_lambda(c, exact=exact)
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(c > 0.0, cl / np.where(c > 0.0, c, 1.0), np.inf)

    def g1(self, cos_theta: ArrayLike, *, exact: bool = False) -> np.ndarray:
        """``G1 = cos θ / (cos θ + cos θ Λ)``; 0 where ``cos θ <= 0``."""
        c = np.asarray(cos_theta, dtype=float)
        cl = self.c_lambda(c, exact=exact)
        den = c + cl
        return np.where((c > 0.0) & (den > 0.0), c / np.where(den > 0.0, den, 1.0), 0.0)

    def g(
        self, cos_i: ArrayLike, cos_o: ArrayLike, masking: str = "height-correlated"
    ) -> np.ndarray:
        """Smith G of a direction pair: ``4 ci co × g_over_4cc``."""
        ci, co = np.asarray(cos_i, dtype=float), np.asarray(cos_o, dtype=float)
        gm = g_over_4cc(ci, co, self.c_lambda(ci), self.c_lambda(co), masking)
        return np.asarray(4.0 * ci * co * gm)


class SplineNdf:
    """``log D(θh) = Σ_k c_k B_k(u) − log Z``: K clamped cubic B-splines, uniform knots in u.

    Parameters
    ----------
    n_knots : int
        K >= :data:`MIN_KNOTS`, the number of coefficients (``c_0`` is pinned to 0).
    quad : NdfQuadrature, optional
        The normalisation rule (default :func:`default_quadrature`).

    Raises
    ------
    BadInput
        If K is not an integer >= :data:`MIN_KNOTS`.
    """

    def __init__(self, n_knots: int, quad: NdfQuadrature | None = None):
        if isinstance(n_knots, bool) or int(n_knots) != n_knots or n_knots < MIN_KNOTS:
            raise BadInput(
                f"ndf_knots must be an integer >= {MIN_KNOTS}, got {n_knots!r}; e.g. "
                f"{DEFAULT_KNOTS}"
            )
        self.n_knots = int(n_knots)
        self.quad = quad or default_quadrature()
        inner = np.linspace(0.0, 1.0, self.n_knots - 2)
        self.knots = np.concatenate([[0.0] * 3, inner, [1.0] * 3])
        self.basis_nodes = self.basis(self.quad.u)

    def basis(self, u: ArrayLike) -> np.ndarray:
        """(n, K) B-spline basis at u (clipped to [0, 1])."""
        from scipy.interpolate import BSpline

        u = np.clip(np.asarray(u, dtype=float).ravel(), 0.0, 1.0)
        return np.asarray(BSpline.design_matrix(u, self.knots, 3).toarray())

    def basis_theta(self, theta_h: ArrayLike) -> np.ndarray:
        """(n, K) basis at θh (radians, clipped to [0, π/2])."""
        th = np.clip(np.asarray(theta_h, dtype=float).ravel(), 0.0, _HALF_PI)
        return self.basis(np.sqrt(th / _HALF_PI))

    def full(self, coef: ArrayLike) -> np.ndarray:
        """(..., K) coefficients with c_0 = 0 from the (..., K − 1) sampled ones."""
        coef = np.asarray(coef, dtype=float)
        if coef.shape[-1] != self.n_knots - 1:
            raise ValueError(f"expected {self.n_knots - 1} coefficients, got {coef.shape[-1]}")
        return np.concatenate([np.zeros(coef.shape[:-1] + (1,)), coef], axis=-1)

    def log_z(self, coef: ArrayLike) -> np.ndarray:
        """Log Z of sampled coefficients (..., K − 1): shape (...)."""
        s = self.full(coef) @ self.basis_nodes.T
        top = s.max(axis=-1, keepdims=True)
        return np.asarray(top[..., 0] + np.log(np.exp(s - top) @ self.quad.norm_weight))

    def log_d_nodes(self, coef: ArrayLike) -> np.ndarray:
        """(..., N) normalised log D at the quadrature nodes."""
        s = self.full(coef) @ self.basis_nodes.T
        return np.asarray(s - self.log_z(coef)[..., None])

    def log_d_theta(self, theta_h: ArrayLike, coef: ArrayLike) -> np.ndarray:
        """(..., n) normalised log D at θh (``-inf`` beyond π/2)."""
        th = np.asarray(theta_h, dtype=float).ravel()
        s = self.full(coef) @ self.basis_theta(th).T
        out = s - self.log_z(coef)[..., None]
        return np.where(th <= _HALF_PI, out, -np.inf)

    def half_width(self, coef: ArrayLike, n_grid: int = 4096) -> np.ndarray:
        """θ½ (radians): where D first falls to half its peak beyond the peak, shape (...).

        log D is evaluated on ``n_grid`` points uniform in u (dense where narrow peaks are)
        and the crossing of ``max log D − ln 2`` is interpolated linearly in θh; π/2 when D
        stays above half its peak. Batches of 1024 coefficient vectors keep the memory small.
        See :func:`ggx_equivalent_alpha` for a roughness of the same width.
        """
        coef = np.asarray(coef, dtype=float)
        flat = coef.reshape(-1, coef.shape[-1])
        u = np.linspace(0.0, 1.0, n_grid)
        th = _HALF_PI * u * u
        basis = self.basis(u).T
        out = np.empty(flat.shape[0])
        for lo in range(0, flat.shape[0], 1024):
            s = self.full(flat[lo : lo + 1024]) @ basis  # log D up to its constant
            peak = np.argmax(s, axis=1)
            below = (s <= s.max(axis=1, keepdims=True) - math.log(2.0)) & (
                np.arange(n_grid) > peak[:, None]
            )
            hit = below.any(axis=1)
            j = np.where(hit, np.argmax(below, axis=1), n_grid - 1)
            rows = np.arange(j.size)
            target = s[rows, peak] - math.log(2.0)
            s0, s1 = s[rows, j - 1], s[rows, j]
            w = np.clip((s0 - target) / np.where(s0 > s1, s0 - s1, 1.0), 0.0, 1.0)
            out[lo : lo + 1024] = np.where(hit, th[j - 1] + w * (th[j] - th[j - 1]), _HALF_PI)
        return out.reshape(coef.shape[:-1])

    def tabulated(self, coef: ArrayLike) -> TabulatedNdf:
        """The :class:`TabulatedNdf` of one coefficient vector (K − 1,)."""
        return TabulatedNdf(self.log_d_nodes(coef), self.quad, normalise=False)

    def fit(
        self,
        log_d_fn: Callable[[np.ndarray], ArrayLike],
        *,
        floor: float = 40.0,
        n_points: int = 400,
    ) -> np.ndarray:
        """Sampled coefficients (K − 1,) closest to a given log D in least squares.

        Parameters
        ----------
        log_d_fn : callable
            ``log_d_fn(theta_h) -> log D`` (radians; ``-inf`` allowed).
        floor : float
            Target values more than ``floor`` below the peak are raised to it (a narrow
            Beckmann would otherwise dominate with its -1e6 tails).
        n_points : int
            Fit points uniform in u.

        Returns
        -------
        numpy.ndarray
            The coefficients minus c_0 (the constant is the normalisation's).
        """
        u = (np.arange(n_points) + 0.5) / n_points
        th = _HALF_PI * u * u
        with np.errstate(divide="ignore"):
            target = np.asarray(log_d_fn(th), dtype=float)
        target = np.maximum(target, np.max(target) - floor)
        c, *_ = np.linalg.lstsq(self.basis(u), target, rcond=None)
        return np.asarray(c[1:] - c[0])


def ggx_equivalent_alpha(theta_half: ArrayLike) -> np.ndarray:
    """The GGX roughness whose D falls to half its peak at ``theta_half`` (radians).

    D_GGX ∝ 1 / (cos⁴θ (α² + tan²θ)²) is at half its peak where (α² + t²)/(1 + t²) = √2 α²,
    t = tan θ½, so α = t / sqrt(√2 − 1 + √2 t²): exact for a GGX lobe, and for any other NDF
    the GGX roughness of the same width (a single-number summary of a tabulated D). A GGX
    lobe rougher than 2^(−1/4) ≈ 0.84 never falls to half its peak, so θ½ = π/2 gives 0.84.

    Examples
    --------
    >>> import numpy as np
    >>> from bayesbrdf.physics.ndf import ggx_d
    >>> from bayesbrdf.physics.tabulated import ggx_equivalent_alpha
    >>> th = np.linspace(0.0, 0.5, 200001)
    >>> d = ggx_d(np.cos(th), 0.1)
    >>> float(ggx_equivalent_alpha(th[np.argmax(d <= d[0] / 2)]).round(4))
    0.1
    """
    t = np.tan(np.asarray(theta_half, dtype=float))
    return t / np.sqrt(math.sqrt(2.0) - 1.0 + math.sqrt(2.0) * t * t)


@lru_cache(maxsize=16)
def spline_ndf(n_knots: int, n_panels: int = 64) -> SplineNdf:
    """A cached :class:`SplineNdf` on ``default_quadrature(n_panels)`` (default 64 panels)."""
    return SplineNdf(n_knots, default_quadrature(n_panels))


# ---- starting points: the spline closest to a GGX lobe ------------------------------------

#: GGX roughnesses whose closest splines seed the MAP of a tabulated NDF.
NDF_START_ALPHAS = (0.02, 0.05, 0.1, 0.2, 0.4)


def _log_ggx(theta_h: np.ndarray, alpha: float) -> np.ndarray:
    from bayesbrdf.physics.ndf import ggx_d  # scipy: only when a start is made

    with np.errstate(divide="ignore"):
        return np.log(ggx_d(np.cos(theta_h), alpha))


def tabulated_candidates(
    coefficient_names: Sequence[str],
    names: Sequence[str],
    x: np.ndarray,
    alphas: Sequence[float] = NDF_START_ALPHAS,
) -> np.ndarray:
    """MAP candidates for a tabulated NDF: prior draws with a GGX-shaped spline.

    Prior draws of the spline coefficients are random walks, mostly far from any measured
    NDF; a MAP search started from them alone wanders. Each row of ``x`` is repeated once per
    α with the coefficients replaced by the least-squares spline of log D_GGX(α)
    (:meth:`bayesbrdf.physics.tabulated.SplineNdf.fit`) and ``ndf_tau`` by the rms of its
    second differences (at least 0.1).

    Parameters
    ----------
    coefficient_names : sequence of str
        ``ndf_c1`` ... ``ndf_c{K-1}`` (``ModelSpec.ndf_coefficient_names``).
    names : sequence of str
        The columns of ``x`` (they include the coefficient names and ``ndf_tau``).
    x : numpy.ndarray
        (M, P) candidates in natural units, e.g. prior draws.
    alphas : sequence of float
        GGX roughnesses.

    Returns
    -------
    numpy.ndarray
        (len(alphas) · M, P) in natural units.
    """
    names = list(names)
    cols = [names.index(n) for n in coefficient_names]
    tau_col = names.index("ndf_tau")
    ndf = spline_ndf(len(cols) + 1)
    rows = []
    for a in alphas:
        coef = ndf.fit(partial(_log_ggx, alpha=a))
        d2 = np.diff(np.concatenate([[0.0], coef]), 2)
        block = np.array(x, dtype=float, copy=True)
        block[:, cols] = coef
        block[:, tau_col] = max(0.1, float(np.sqrt(np.mean(d2 * d2))))
        rows.append(block)
    return np.vstack(rows)


def tabulated_from_ggx(
    coefficient_names: Sequence[str],
    names: Sequence[str],
    ggx: dict[str, float],
) -> dict[str, float]:
    """A start for a tabulated NDF from a GGX fit: the spline closest to its D.

    Every parameter the two models share is copied; ``alpha`` becomes the coefficients of
    the least-squares spline of log D_GGX(α) and ``ndf_tau`` the rms of their second
    differences (at least 0.1). This is the "MAP of a nested model mapped into this one's
    parameters" of :func:`bayesbrdf.fitting.fit_table`'s ``starts``.

    Parameters
    ----------
    coefficient_names : sequence of str
        ``ModelSpec.ndf_coefficient_names`` of the tabulated model.
    names : sequence of str
        Every sampled name of the tabulated model (``sigma0`` too).
    ggx : dict
        The GGX model's values (natural units), ``alpha`` included.

    Returns
    -------
    dict
        A value for every name in ``names``.
    """
    row = np.array([[float(ggx.get(n, 0.0)) for n in names]])
    full = tabulated_candidates(coefficient_names, names, row, alphas=(float(ggx["alpha"]),))
    missing = [n for n in names if n not in ggx and n not in coefficient_names and n != "ndf_tau"]
    if missing:
        raise ValueError(f"the GGX values lack {missing[0]!r}")
    return dict(zip(names, full[0].tolist(), strict=True))
