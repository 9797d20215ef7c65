"""The derivative test of Holzschuch & Pacanowski (2015), on φd-reduced data (DESIGN §5).

A diffraction lobe ``S(f)`` is a function of ``f = 2 sin θh cos θd / λ`` alone, so where it
shapes the BRDF the gradient of ``log ρ`` is parallel to ``∇f``. The test measures, per cell
and channel, the normalised statistic

    N = T / (|∇ log ρ| |t|),    T = ∂θh log ρ · sin θh sin θd + ∂θd log ρ · cos θh cos θd,

the sine of the angle between ``∇ log ρ`` and ``∇f`` (``t`` is the iso-f direction). It does
not depend on λ, on the scale of ρ, or on adding a constant (a Lambertian term) to ρ.

Ingredients, all computed from a :class:`bayesbrdf.reduction.Reduced`:

- Gradients by second-order finite differences on the real grid: in ``u = sqrt(θh/(π/2))``
  (uniform on the MERL grid; ``∂θh = ∂u / (π u)``) and in the real θd angles; central
  differences where both neighbours are usable, one-sided three-point differences next to a
  masked cell or an edge, masked otherwise.
- ``Δ = sin θh sin θd / |t|``, the ``|N|`` of a function of θh alone: the most the test can
  see in a cell (``Δ → 0`` at θh = 0 or θd = 0).
- ``σ_N``: the mirror-bin noise of ``y`` (``Reduced.sigma_y``, independent between cells)
  propagated through the stencil: with ``s`` the gradient's largest noise sd over ``|∇ log ρ|``
  (the angle noise), ``σ_N² = (1 − N²) s² + ½ N² s⁴`` (the delta method to second order, so
  that ``|N| = 1`` does not get ``σ_N = 0``).
- ``N_S``: the N of a specular-only explanation (see :func:`specular_reference`).
- The prior ``π = P(diffraction shapes the cell)`` from the likelihood ratio of DESIGN §5
  (:func:`ratio_prior`), or the paper's hard rule (:func:`threshold_prior`).

Masks (a cell and channel is ``valid`` only if all hold): the cell and its stencil cells are
``Reduced.valid``; θd below the reduction's cut; every stencil cell is fully measurable
(θh + θd < 90° over all φd) unless all its φd bins are valid; a stencil exists in both
directions (θh > 0); ``|t| > 0`` (guards (0, 90°) and (90°, 0)); the gradient is not flat:
``|∇ log ρ| > FLAT_FLOOR`` and ``|∇ log ρ|`` exceeds three times its largest noise sd (in any
direction: angle noise below ``MAX_ANGLE_NOISE`` = 1/3 rad). Masked cells hold ``N = 0``,
``σ_N = 0``, ``N_S = 0`` and the neutral prior ``π = ½``.
"""

import functools
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from bayesbrdf.core.atomic import atomic_path
from bayesbrdf.core.errors import BadInput
from bayesbrdf.core.table import CHANNELS
from bayesbrdf.reduction import Reduced

__all__ = [
    "AUTO_MIN_CELLS",
    "AUTO_MIN_DELTA",
    "AUTO_MIN_PRIOR",
    "DEFAULT_MIN_DISCRIMINABILITY",
    "DEFAULT_PI_MIN",
    "DEFAULT_TAU",
    "DEFAULT_THRESHOLD",
    "FLAT_FLOOR",
    "MAP_ARRAYS",
    "MAX_ANGLE_NOISE",
    "PRIORS",
    "SPECULAR_ALPHAS",
    "DetTest",
    "SpecularFit",
    "Stencil",
    "auto_includes_diffraction",
    "build_stencil",
    "check_settings",
    "discriminability",
    "fit_specular",
    "n_diffraction_cells",
    "ratio_prior",
    "run_dettest",
    "specular_reference",
    "threshold_prior",
]

DEFAULT_THRESHOLD = 0.01
DEFAULT_MIN_DISCRIMINABILITY = 0.1
DEFAULT_TAU = 0.02
DEFAULT_PI_MIN = 1e-3
PRIORS = ("ratio", "threshold")
#: DESIGN §4: ``auto`` includes diffraction with at least this many cells ...
AUTO_MIN_CELLS = 200
#: ... whose prior exceeds this ...
AUTO_MIN_PRIOR = 0.9
#: ... and whose discriminability exceeds this.
AUTO_MIN_DELTA = 0.3
#: |∇ log ρ| (per radian) at or below which a cell is flat whatever the noise.
FLAT_FLOOR = 1e-8
#: Angle noise of the gradient direction (radians) above which a cell is flat (lost in noise).
MAX_ANGLE_NOISE = 1.0 / 3.0
#: Roughness grid of the reference fit behind N_S (log-spaced over the prior range 1e-4 to 1).
SPECULAR_ALPHAS = tuple(float(a) for a in np.geomspace(1e-4, 1.0, 20))
#: Names of the arrays :meth:`DetTest.save_map` writes, in order.
MAP_ARRAYS = ("theta_h", "theta_d", "N", "sigma_N", "delta", "prior", "N_S", "valid")

_OFFSETS = (-2, -1, 0, 1, 2)
#: Three-point stencils by preference: central, forward, backward (offsets along the axis).
_STENCILS = ((-1, 0, 1), (0, 1, 2), (-2, -1, 0))
_TINY = 1e-12


# ---- finite differences -----------------------------------------------------------------------


def _shift(a: np.ndarray, k: int, axis: int) -> np.ndarray:
    """``out[..., i, ...] = a[..., i + k, ...]`` along ``axis``, zero (False) beyond the edge."""
    if k == 0:
        return a
    out = np.zeros_like(a)
    n = a.shape[axis]
    src = [slice(None)] * a.ndim
    dst = [slice(None)] * a.ndim
    if k > 0:
        src[axis], dst[axis] = slice(k, None), slice(0, n - k)
    else:
        src[axis], dst[axis] = slice(0, n + k), slice(-k, None)
    out[tuple(dst)] = a[tuple(src)]
    return out


def _lagrange_weights(x: np.ndarray, offsets: tuple[int, int, int]) -> np.ndarray:
    """Weights of the derivative at ``x[i]`` of the parabola through ``x[i + o]``, o in offsets.

    Returns an array (3, n); entries whose nodes fall outside the grid are 0.
    """
    n = x.size
    step = x[1] - x[0]
    # Pad linearly so that every node exists; the padded weights are never used.
    xp = np.concatenate([x[0] - step * np.array([2.0, 1.0]), x, x[-1] + step * np.array([1, 2])])
    i = np.arange(n) + 2
    nodes = [xp[i + o] for o in offsets]
    x0 = x
    w = np.zeros((3, n))
    for j in range(3):
        others = [nodes[m] for m in range(3) if m != j]
        num = (x0 - others[0]) + (x0 - others[1])
        den = (nodes[j] - others[0]) * (nodes[j] - others[1])
        w[j] = num / den
    inside = np.ones(n, dtype=bool)
    for o in offsets:
        inside &= (np.arange(n) + o >= 0) & (np.arange(n) + o < n)
    return np.where(inside, w, 0.0)


def _axis_weights(x: np.ndarray, usable: np.ndarray, axis: int) -> tuple[np.ndarray, np.ndarray]:
    """Per-cell derivative weights along one grid axis.

    Parameters
    ----------
    x : numpy.ndarray
        (n,) coordinates of the axis (uniform or not).
    usable : numpy.ndarray
        (90, 90, 3) bool, cells whose value may enter a stencil.
    axis : int
        0 (θh) or 1 (θd).

    Returns
    -------
    weights : numpy.ndarray
        (5, 90, 90, 3) weights of the values at offsets -2..2 along ``axis``.
    ok : numpy.ndarray
        (90, 90, 3) bool, cells that got a stencil.
    """
    shape = [1, 1, 1]
    shape[axis] = x.size
    weights = np.zeros((len(_OFFSETS), *usable.shape))
    ok = np.zeros(usable.shape, dtype=bool)
    for offsets in _STENCILS:
        avail = usable.copy()
        for o in offsets:
            avail &= _shift(usable, o, axis)
        take = avail & ~ok
        w = _lagrange_weights(x, offsets)
        for j, o in enumerate(offsets):
            weights[_OFFSETS.index(o)] += np.where(take, w[j].reshape(shape), 0.0)
        ok |= take
    return weights, ok


def discriminability(theta_h: np.ndarray, theta_d: np.ndarray) -> np.ndarray:
    """``Δ = sin θh sin θd / |t|`` on the grid: the ``|N|`` of a function of θh alone.

    Parameters
    ----------
    theta_h, theta_d : numpy.ndarray
        (n_h,) and (n_d,) angles in radians.

    Returns
    -------
    numpy.ndarray
        (n_h, n_d), in [0, 1]; 0 where ``|t| = 0``.
    """
    t_h, t_d, t_norm = _iso_f_direction(theta_h, theta_d)
    return np.divide(t_h, t_norm, out=np.zeros_like(t_h), where=t_norm > _TINY)


def _iso_f_direction(theta_h, theta_d) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``t = (sin θh sin θd, cos θh cos θd)`` and ``|t|`` on the grid, each (n_h, n_d)."""
    th, td = np.asarray(theta_h)[:, None], np.asarray(theta_d)[None, :]
    t_h = np.sin(th) * np.sin(td)
    t_d = np.cos(th) * np.cos(td)
    return t_h, t_d, np.hypot(t_h, t_d)


@dataclass(frozen=True, eq=False)
class Stencil:
    """The test's finite-difference stencil, fixed by the data's masks.

    Apply it to any ``(..., 90, 90, 3)`` array of ``log ρ`` (e.g. a model's reduced
    prediction ``log(mean + eps)``) to get that array's N with the data's stencil and masks.

    Attributes
    ----------
    theta_h, theta_d : numpy.ndarray
        (90,) cell angles, radians.
    w_h, w_d : numpy.ndarray
        (5, 90, 90, 3) weights of ``∂/∂θh`` and ``∂/∂θd`` (per radian) on the values at
        offsets -2..2 along θh and θd; zero outside ``valid``.
    valid : numpy.ndarray
        (90, 90, 3) bool, the cells where N is defined; N is 0 elsewhere.
    """

    theta_h: np.ndarray
    theta_d: np.ndarray
    w_h: np.ndarray
    w_d: np.ndarray
    valid: np.ndarray

    def with_mask(self, valid: np.ndarray) -> "Stencil":
        """The same stencil restricted to ``valid`` (which must be a subset of ``self.valid``)."""
        valid = self.valid & valid
        return replace(self, w_h=self.w_h * valid, w_d=self.w_d * valid, valid=valid)

    @functools.cached_property
    def reads(self) -> np.ndarray:
        """(90, 90, 3) bool, the cells whose values some stencil reads."""
        reads = np.zeros(self.valid.shape, dtype=bool)
        for j, k in enumerate(_OFFSETS):
            # The cell at i + k is read when the weight at offset k of cell i is non-zero.
            reads |= _shift(self.w_h[j] != 0.0, -k, 0) | _shift(self.w_d[j] != 0.0, -k, 1)
        return reads

    def gradient(self, log_rho: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(∂θh log ρ, ∂θd log ρ)`` per radian, each ``(..., 90, 90, 3)``; 0 outside ``valid``.

        Raises
        ------
        ValueError
            If the array does not end in (90, 90, 3), or if a value a stencil uses is not
            finite.
        """
        y = np.asarray(log_rho, dtype=float)
        if y.shape[-3:] != self.valid.shape:
            raise ValueError(f"log_rho must end in {self.valid.shape}, got {y.shape}")
        reads = self.reads
        if not np.isfinite(y[..., reads]).all():
            raise ValueError("log_rho is not finite in a cell the stencil uses")
        y = np.where(reads, y, 0.0)
        g_h = sum(self.w_h[j] * _shift(y, k, -3) for j, k in enumerate(_OFFSETS))
        g_d = sum(self.w_d[j] * _shift(y, k, -2) for j, k in enumerate(_OFFSETS))
        return g_h, g_d

    def normalised(self, g_h: np.ndarray, g_d: np.ndarray) -> np.ndarray:
        """N from a gradient: ``(g · t) / (|g| |t|)``; 0 where ``|g| = 0`` or outside ``valid``."""
        t_h, t_d, t_norm = (a[..., None] for a in _iso_f_direction(self.theta_h, self.theta_d))
        g_norm = np.hypot(g_h, g_d)
        den = g_norm * t_norm
        ok = self.valid & (den > 0.0)
        n = np.divide(g_h * t_h + g_d * t_d, den, out=np.zeros(np.shape(den)), where=ok)
        return np.clip(n, -1.0, 1.0)

    def __call__(self, log_rho: np.ndarray) -> np.ndarray:
        """N of ``log_rho`` (``(..., 90, 90, 3)``) with this stencil; 0 outside ``valid``."""
        return self.normalised(*self.gradient(log_rho))

    def gradient_covariance(self, sigma_y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(var g_h, var g_d, cov(g_h, g_d))`` for independent cell noise of sd ``sigma_y``.

        The θh and θd stencils of a cell share only the cell itself, so the covariance is
        the product of the two centre weights times the cell's variance.
        """
        s2 = np.asarray(sigma_y, dtype=float) ** 2
        var_h = sum(self.w_h[j] ** 2 * _shift(s2, k, 0) for j, k in enumerate(_OFFSETS))
        var_d = sum(self.w_d[j] ** 2 * _shift(s2, k, 1) for j, k in enumerate(_OFFSETS))
        centre = _OFFSETS.index(0)
        cov = self.w_h[centre] * self.w_d[centre] * s2
        return var_h, var_d, cov


def build_stencil(theta_h: np.ndarray, theta_d: np.ndarray, usable: np.ndarray) -> Stencil:
    """The stencil on a grid given the cells whose values may be used.

    Parameters
    ----------
    theta_h, theta_d : numpy.ndarray
        (90,) cell angles, radians; θh is differentiated in ``u = sqrt(θh/(π/2))``.
    usable : numpy.ndarray
        (90, 90, 3) bool.

    Returns
    -------
    Stencil
        ``valid`` = usable cells with a stencil in both directions, θh > 0 and ``|t| > 0``.
    """
    theta_h = np.asarray(theta_h, dtype=float)
    theta_d = np.asarray(theta_d, dtype=float)
    usable = np.asarray(usable, dtype=bool)
    u = np.sqrt(theta_h / (0.5 * np.pi))
    w_u, ok_h = _axis_weights(u, usable, axis=0)
    w_d, ok_d = _axis_weights(theta_d, usable, axis=1)
    # ∂/∂θh = ∂/∂u · du/dθh = ∂/∂u / (π u); undefined at u = 0.
    dudth = np.divide(1.0, np.pi * u, out=np.zeros_like(u), where=u > 0.0)
    w_h = w_u * dudth[None, :, None, None]
    _, _, t_norm = _iso_f_direction(theta_h, theta_d)
    valid = usable & ok_h & ok_d & (u > 0.0)[:, None, None] & (t_norm > _TINY)[..., None]
    return Stencil(theta_h=theta_h, theta_d=theta_d, w_h=w_h, w_d=w_d, valid=valid).with_mask(valid)


# ---- the specular reference N_S ---------------------------------------------------------------


def _ggx_phi_mean(theta_h, theta_d, phi_d, bins, alphas) -> np.ndarray:
    """φd mean over ``bins`` of ``D G / (4 cos θi cos θo)`` for each α; shape (n_α, ...).

    ``theta_h``, ``theta_d``: (...,); ``phi_d``: (n_φ,); ``bins``: (..., n_φ) bool. Cells
    without a bin above the horizon get 0. G is the height-correlated Smith term of GGX,
    ``1 / (1 + Λ(θi) + Λ(θo))`` with ``Λ = (sqrt(1 + α² tan²θ) − 1) / 2``, written out here
    so that tan²θ and the cosines are computed once for the whole α grid (the test checks it
    against :mod:`bayesbrdf.physics.ndf`).
    """
    # Imported here: physics.ndf loads scipy.special, which `bayesbrdf --help` should not pay.
    from bayesbrdf.physics.ndf import ggx_d

    th = np.asarray(theta_h, dtype=float)
    td = np.asarray(theta_d, dtype=float)[..., None]
    a = np.cos(th)[..., None] * np.cos(td)
    b = np.sin(th)[..., None] * np.sin(td) * np.cos(phi_d)
    cos_i, cos_o = a - b, a + b
    ok = bins & (cos_i > 0.0) & (cos_o > 0.0)
    cos_i, cos_o = np.where(ok, cos_i, 1.0), np.where(ok, cos_o, 1.0)
    tan2_i, tan2_o = 1.0 / cos_i**2 - 1.0, 1.0 / cos_o**2 - 1.0
    weight = np.where(ok, 0.25 / (cos_i * cos_o), 0.0) / np.maximum(ok.sum(-1), 1)[..., None]
    out = np.empty((len(alphas), *ok.shape[:-1]))
    for k, alpha in enumerate(alphas):
        a2 = alpha * alpha
        g = 2.0 / (np.sqrt(1.0 + a2 * tan2_i) + np.sqrt(1.0 + a2 * tan2_o))
        out[k] = ggx_d(np.cos(th), alpha) * np.einsum("...k,...k->...", g, weight)
    return out


@functools.lru_cache(maxsize=4)
def _ggx_log_shape_cached(key: tuple) -> np.ndarray:
    theta_h, theta_d, phi_d, alphas = (np.frombuffer(k) for k in key)
    th, td = np.meshgrid(theta_h, theta_d, indexing="ij")
    bins = np.ones((*th.shape, phi_d.size), dtype=bool)
    mean = _ggx_phi_mean(th, td, phi_d, bins, tuple(alphas))
    shape = np.log(np.maximum(mean, 1e-300))
    shape.setflags(write=False)
    return shape


def _ggx_log_shape(theta_h, theta_d, phi_d, alphas) -> np.ndarray:
    """The log of the GGX φd mean over all above-horizon bins, (n_α, 90, 90); cached in memory."""
    key = tuple(
        np.ascontiguousarray(a, dtype=float).tobytes() for a in (theta_h, theta_d, phi_d, alphas)
    )
    return _ggx_log_shape_cached(key)


def _ggx_log_means(
    reduced: Reduced, alphas: tuple[float, ...], cells: np.ndarray, *, cached: bool
) -> np.ndarray:
    """Log of the GGX φd mean over each cell's valid bins, (n_α, 90, 90, 3).

    Only ``cells`` ((90, 90, 3) bool) are filled (the rest hold 0). The means over all
    above-horizon bins come from the in-memory cache (``cached``) or are computed for these
    cells; cells whose valid bins differ from the above-horizon ones (missing measurements)
    are recomputed over their own bins.
    """
    above = _horizon(reduced.theta_h, reduced.theta_d, reduced.phi_d)
    if cached:
        base = _ggx_log_shape(reduced.theta_h, reduced.theta_d, reduced.phi_d, alphas)
    else:
        base = np.zeros((len(alphas), reduced.theta_h.size, reduced.theta_d.size))
        ih, jd = np.nonzero(cells.any(axis=-1))
        mean = _ggx_phi_mean(
            reduced.theta_h[ih], reduced.theta_d[jd], reduced.phi_d, above[ih, jd], alphas
        )
        base[:, ih, jd] = _log(mean)
    log_m = np.repeat(base[..., None], len(CHANNELS), axis=-1)
    ih, jd, ch = np.nonzero(cells)
    differs = (reduced.bins[ih, jd, :, ch] != above[ih, jd]).any(axis=-1)
    ih, jd, ch = ih[differs], jd[differs], ch[differs]
    if ih.size:
        bins = reduced.bins[ih, jd, :, ch]
        mean = _ggx_phi_mean(reduced.theta_h[ih], reduced.theta_d[jd], reduced.phi_d, bins, alphas)
        log_m[:, ih, jd, ch] = _log(mean)
    return np.where(cells, log_m, 0.0)


def _log(x: np.ndarray) -> np.ndarray:
    return np.log(np.maximum(x, 1e-300))


#: Shapes of the f-only term of the reference fit: β = b/λ (so β x = b f) and the PSD exponent.
F_LOBE_BETAS = tuple(float(b) for b in np.geomspace(0.5, 1000.0, 12))
F_LOBE_EXPONENTS = (0.25, 0.5, 1.0, 1.5, 2.0, 3.0, 4.0, 6.0, 9.0)


@dataclass(frozen=True, eq=False)
class SpecularFit:
    """The fit behind N_S: Lambert + GGX with Schlick Fresnel, plus an f-only term.

    Per channel, least squares in relative error ``(mean − fit) / (mean + eps)`` over the
    test's usable cells::

        mean ≈ lambert + ks M_α(θh, θd) (F0 + (1 − F0) w) + A (1 + β² x²)^(−(c+1)/2)

    with ``w = (1 − cos θd)⁵``, ``x = 2 sin θh cos θd`` and ``M_α`` the φd mean of
    ``D G / (4 cos θi cos θo)`` (GGX, height-correlated Smith) over the cell's valid bins.
    α is shared by the channels; each channel has its own linear, non-negative ``lambert``,
    ``ks F0``, ``ks (1 − F0)`` and ``A`` (so 0 ≤ F0 ≤ 1) and its own shape (β, c) of the
    f-only term, chosen on a grid. The f-only term is the 2015 diffraction lobe with β = b/λ
    free per channel: it takes the diffraction-shaped part of the data, so that the GGX lobe
    is not stretched to imitate it (a specular-only fit of a material with a strong
    diffraction lobe would fit α to the diffraction lobe and give an N_S close to the
    diffraction lobe's own N). No wavelength is assumed.

    Attributes
    ----------
    alpha : float
        The roughness.
    lambert, ks, F0 : numpy.ndarray
        (3,) per channel: ``lambert`` = kd/π in 1/sr, the lobe's scale, Schlick's F0 (1 where
        a channel got no specular lobe).
    f_amplitude, f_beta, f_exponent : numpy.ndarray
        (3,) per channel: A (1/sr), β and c of the f-only term (A = 0: none).
    rms : numpy.ndarray
        (3,) relative rms residual per channel (0 for a channel without cells).
    log_lobe : numpy.ndarray
        (90, 90, 3) log of the specular lobe's shape ``M_α (F0 + (1 − F0) w)`` without its
        scale; what N_S differentiates.
    """

    alpha: float
    lambert: np.ndarray
    ks: np.ndarray
    F0: np.ndarray
    f_amplitude: np.ndarray
    f_beta: np.ndarray
    f_exponent: np.ndarray
    rms: np.ndarray
    log_lobe: np.ndarray = field(repr=False)

    def to_json(self) -> dict:
        """α, and per channel (keyed R, G, B) the fitted coefficients and residual."""
        per = {
            "lambert": self.lambert,
            "ks": self.ks,
            "F0": self.F0,
            "f_amplitude": self.f_amplitude,
            "f_beta": self.f_beta,
            "f_exponent": self.f_exponent,
            "rms": self.rms,
        }
        out: dict = {"alpha": float(self.alpha)}
        for key, values in per.items():
            out[key] = {ch: float(v) for ch, v in zip(CHANNELS, values, strict=True)}
        return out


def _nonneg_lstsq(gram: np.ndarray, rhs: np.ndarray, c0: np.ndarray | float):
    """Batched ``min c0 − 2 c·rhs + c·gram·c`` over ``c ≥ 0``, by every active set.

    ``gram`` (..., k, k), ``rhs`` (..., k), ``c0`` (...); k is small (4). The problem is
    convex, so the best feasible solution over all supports is the optimum. Returns the
    costs (...) and coefficients (..., k).
    """
    k = rhs.shape[-1]
    best_cost = np.broadcast_to(c0, rhs.shape[:-1]).astype(float)
    best = np.zeros(rhs.shape)
    # A relative ridge keeps nearly collinear columns (a flat f-only shape) solvable.
    ridge = 1e-10 * np.trace(gram, axis1=-2, axis2=-1)[..., None, None] + 1e-300
    for subset in range(1, 2**k):
        idx = [j for j in range(k) if subset >> j & 1]
        sub = gram[..., idx, :][..., :, idx] + ridge * np.eye(len(idx))
        coef_s = np.linalg.solve(sub, rhs[..., idx, None])[..., 0]
        coef = np.zeros(rhs.shape)
        coef[..., idx] = coef_s
        cost = c0 - 2.0 * np.einsum("...k,...k->...", coef, rhs)
        cost += np.einsum("...k,...kl,...l->...", coef, gram, coef)
        better = (coef_s >= 0.0).all(axis=-1) & (cost < best_cost)
        best_cost = np.where(better, cost, best_cost)
        best = np.where(better[..., None], coef, best)
    return np.maximum(best_cost, 0.0), best


def _schlick_weight(theta_d: np.ndarray) -> np.ndarray:
    """``w = (1 − cos θd)⁵`` as (1, 90, 1): Schlick's ``F = F0 (1 − w) + w``."""
    return ((1.0 - np.cos(theta_d)) ** 5)[None, :, None]


def _f_lobe_shapes(reduced: Reduced) -> tuple[np.ndarray, np.ndarray]:
    """The f-only shapes (K, 90, 90) on the grid of (β, c), and their (β, c) as (K, 2)."""
    x = 2.0 * np.sin(reduced.theta_h)[:, None] * np.cos(reduced.theta_d)[None, :]
    params = np.array([(b, c) for b in F_LOBE_BETAS for c in F_LOBE_EXPONENTS])
    beta, expo = params[:, 0, None, None], params[:, 1, None, None]
    return (1.0 + (beta * x) ** 2) ** (-(expo + 1.0) / 2.0), params


def _fit_coefficients(
    reduced: Reduced, cells: np.ndarray, log_m: np.ndarray, shapes: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Least squares for every α of ``log_m`` (n_α, 90, 90, 3) and f-only shape (K, 90, 90).

    Returns, per α and channel, the best mean squared relative residual over the shapes
    (n_α, 3), the index of that shape (n_α, 3) and the coefficients
    ``(lambert, ks F0, ks (1 − F0), A)`` (n_α, 3, 4).
    """
    w = _schlick_weight(reduced.theta_d)[..., 0]  # (1, 90): varies along θd
    n_alpha, n_shape = log_m.shape[0], shapes.shape[0]
    costs = np.zeros((n_alpha, len(CHANNELS)))
    best_shape = np.zeros((n_alpha, len(CHANNELS)), dtype=int)
    coefs = np.zeros((n_alpha, len(CHANNELS), 4))
    for c in range(len(CHANNELS)):
        sel = cells[..., c]
        n = int(sel.sum())
        if not n:
            continue
        data = reduced.mean[..., c][sel]
        scale = 1.0 / (data + reduced.eps)
        m = np.exp(log_m[..., c][:, sel])  # (n_α, n)
        w_sel = np.broadcast_to(w, sel.shape)[sel]
        # Every column, divided by the datum (a relative residual): 1, M, M w, shapes.
        z = np.concatenate([scale[None], m * scale, m * w_sel * scale, shapes[:, sel] * scale])
        target = data * scale
        # Only the blocks a problem uses: [1, M, M w] against every column, and the diagonal
        # of the shapes' block (one shape per problem). einsum rather than a BLAS product:
        # on a busy machine multi-threaded OpenBLAS oversubscribes the cores (measured:
        # the whole test 0.8 s instead of 0.3 s with one other process on two cores).
        n_lin = 1 + 2 * n_alpha
        gram_all = np.zeros((z.shape[0], z.shape[0]))
        gram_all[:n_lin] = np.einsum("kn,ln->kl", z[:n_lin], z) / n
        gram_all[n_lin:, :n_lin] = gram_all[:n_lin, n_lin:].T
        diag = np.arange(n_lin, z.shape[0])
        gram_all[diag, diag] = np.einsum("kn,kn->k", z[n_lin:], z[n_lin:]) / n
        rhs_all = np.einsum("kn,n->k", z, target) / n
        # Problem (α, shape) uses columns [1, M_α, M_α w, S_shape].
        a = np.arange(n_alpha)[:, None]
        k = np.arange(n_shape)[None, :]
        idx = np.stack(np.broadcast_arrays(0 * a, 1 + a, 1 + n_alpha + a, 1 + 2 * n_alpha + k), -1)
        gram = gram_all[idx[..., :, None], idx[..., None, :]]
        cost, coef = _nonneg_lstsq(gram, rhs_all[idx], float(target @ target) / n)
        best = np.argmin(cost, axis=1)
        costs[:, c] = cost[np.arange(n_alpha), best]
        best_shape[:, c] = best
        coefs[:, c] = coef[np.arange(n_alpha), best]
    return costs, best_shape, coefs


def fit_specular(
    reduced: Reduced, cells: np.ndarray, *, alphas: tuple[float, ...] = SPECULAR_ALPHAS
) -> SpecularFit:
    """Fit Lambert + GGX (Schlick Fresnel) + an f-only term to the reduced means.

    α is found on the cached grid ``alphas`` (total cost over channels, each channel at its
    best f-only shape), refined by a parabola through the three best nodes in log α, and the
    linear coefficients are refitted at that α with its exact φd means. See
    :class:`SpecularFit` for the model.

    Parameters
    ----------
    reduced : Reduced
        The data.
    cells : numpy.ndarray
        (90, 90, 3) bool, the cells to fit.
    alphas : tuple of float
        The α grid (log-spaced, increasing).

    Returns
    -------
    SpecularFit
    """
    shapes, shape_params = _f_lobe_shapes(reduced)
    log_m = _ggx_log_means(reduced, alphas, cells, cached=True)
    costs, _, _ = _fit_coefficients(reduced, cells, log_m, shapes)
    total = costs.sum(axis=1)
    k = int(np.argmin(total))
    log_a = np.log(np.asarray(alphas, dtype=float))
    log_alpha = log_a[k]
    if 0 < k < len(alphas) - 1:
        # Vertex of the parabola through the three nodes (uniform in log α).
        c_m, c_0, c_p = total[k - 1 : k + 2]
        curvature = c_m - 2.0 * c_0 + c_p
        if curvature > 0.0:
            step = log_a[k + 1] - log_a[k]
            log_alpha += step * float(np.clip(0.5 * (c_m - c_p) / curvature, -1.0, 1.0))
    alpha = float(np.exp(log_alpha))
    log_m = _ggx_log_means(reduced, (alpha,), cells, cached=False)
    costs, best_shape, coefs = _fit_coefficients(reduced, cells, log_m, shapes)
    lambert, ks_f0, ks_rest, amplitude = coefs[0].T  # ks F0 and ks (1 − F0)
    ks = ks_f0 + ks_rest
    f0 = np.divide(ks_f0, ks, out=np.ones_like(ks), where=ks > 0.0)
    w = _schlick_weight(reduced.theta_d)
    log_fresnel = np.log(f0 + (1.0 - f0) * w)  # finite: F ≥ w > 0 for θd > 0, F0 ≥ 0
    params = shape_params[best_shape[0]]
    return SpecularFit(
        alpha=alpha,
        lambert=lambert,
        ks=ks,
        F0=f0,
        f_amplitude=amplitude,
        f_beta=np.where(amplitude > 0.0, params[:, 0], 0.0),
        f_exponent=np.where(amplitude > 0.0, params[:, 1], 0.0),
        rms=np.sqrt(costs[0]),
        log_lobe=log_m[0] + log_fresnel,
    )


def specular_reference(stencil: Stencil, fit: SpecularFit) -> np.ndarray:
    """N_S: the N that the specular-only explanation ``fit`` gives in each cell.

    The fitted specular lobe (``fit.log_lobe``) through the data's stencil. The Lambertian
    term is left out: adding a constant to ρ does not turn ∇ρ, so it does not change N;
    neither does the lobe's scale. A channel where the fit found no specular lobe
    (``ks = 0``) gets ``N_S = 0``: a Lambertian explanation has no direction to compare with,
    and the ratio prior is then ½.

    Returns
    -------
    numpy.ndarray
        (90, 90, 3); 0 outside ``stencil.valid``.
    """
    return stencil(fit.log_lobe) * (fit.ks > 0.0)


@functools.lru_cache(maxsize=4)
def _horizon_cached(key: tuple) -> np.ndarray:
    theta_h, theta_d, phi_d = (np.frombuffer(k) for k in key)
    a = np.cos(theta_h)[:, None, None] * np.cos(theta_d)[None, :, None]
    b = np.sin(theta_h)[:, None, None] * np.sin(theta_d)[None, :, None] * np.cos(phi_d)
    ok = (a - b > 0.0) & (a + b > 0.0)
    ok.setflags(write=False)
    return ok


def _horizon(theta_h, theta_d, phi_d) -> np.ndarray:
    """(90, 90, 180) bool, both directions above the horizon at the bin angles; cached."""
    key = tuple(np.ascontiguousarray(a, dtype=float).tobytes() for a in (theta_h, theta_d, phi_d))
    return _horizon_cached(key)


# ---- priors -----------------------------------------------------------------------------------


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


# ---- the result -------------------------------------------------------------------------------


def _ratio(num: int, den: int) -> float | None:
    return float(num) / float(den) if den else None


@dataclass(frozen=True, eq=False)
class DetTest:
    """Result of the derivative test on one source.

    Arrays are finite everywhere; masked cells (``valid`` False) hold ``N = 0``,
    ``sigma_N = 0``, ``N_S = 0`` and ``prior = 0.5``.

    Attributes
    ----------
    theta_h, theta_d : numpy.ndarray
        (90,) cell angles, radians.
    N : numpy.ndarray
        (90, 90, 3) normalised statistic, in [-1, 1].
    sigma_N : numpy.ndarray
        (90, 90, 3) its noise sd, in [0, 1].
    delta : numpy.ndarray
        (90, 90) discriminability Δ.
    prior : numpy.ndarray
        (90, 90, 3) π = P(diffraction shapes the cell).
    N_S : numpy.ndarray
        (90, 90, 3) specular reference.
    valid : numpy.ndarray
        (90, 90, 3) bool.
    log_rho : numpy.ndarray
        (90, 90, 3) the data's ``y = log(mean + eps)`` (for plots; 0 where not measured).
    measured : numpy.ndarray
        (90, 90, 3) bool, ``Reduced.valid`` (where ``log_rho`` means something).
    stencil : Stencil
        The stencil and masks, for a model's own N.
    reference : SpecularFit or None
        The fit whose specular lobe gives N_S.
    threshold, min_discriminability, tau, pi_min : float
        The settings used.
    prior_kind : str
        ``"ratio"`` or ``"threshold"``.
    name : str
        The source's name.
    """

    theta_h: np.ndarray
    theta_d: np.ndarray
    N: np.ndarray
    sigma_N: np.ndarray
    delta: np.ndarray
    prior: np.ndarray
    N_S: np.ndarray
    valid: np.ndarray
    log_rho: np.ndarray
    measured: np.ndarray
    stencil: Stencil = field(repr=False)
    reference: SpecularFit | None = field(default=None, repr=False)
    threshold: float = DEFAULT_THRESHOLD
    prior_kind: str = "ratio"
    min_discriminability: float = DEFAULT_MIN_DISCRIMINABILITY
    tau: float = DEFAULT_TAU
    pi_min: float = DEFAULT_PI_MIN
    name: str = ""

    @property
    def sigma(self) -> np.ndarray:
        """(90, 90, 3) the σ of the likelihood ratio, ``sqrt(σ_N² + τ²)``."""
        return np.sqrt(self.sigma_N**2 + self.tau**2)

    @property
    def below_threshold(self) -> np.ndarray:
        """(90, 90, 3) bool, valid cells with ``|N| < threshold`` (the paper's diffraction)."""
        return self.valid & (np.abs(self.N) < self.threshold)

    @property
    def discriminable(self) -> np.ndarray:
        """(90, 90, 3) bool, valid cells with ``Δ ≥ min_discriminability``."""
        return self.valid & (self.delta >= self.min_discriminability)[..., None]

    def channel_summary(self) -> dict[str, dict]:
        """Per channel: both fractions, ``n_valid``, ``n_discriminable`` and ``mean_prior``.

        ``diffraction_fraction`` = share of valid cells with ``|N| < threshold``;
        ``discriminable_fraction`` = the same share among valid cells with ``Δ ≥ Δ_min``.
        None where the channel has no such cell.
        """
        out = {}
        below, disc = self.below_threshold, self.discriminable
        for c, name in enumerate(CHANNELS):
            n_valid = int(self.valid[..., c].sum())
            n_disc = int(disc[..., c].sum())
            out[name] = {
                "diffraction_fraction": _ratio(int(below[..., c].sum()), n_valid),
                "discriminable_fraction": _ratio(int((below & disc)[..., c].sum()), n_disc),
                "n_valid": n_valid,
                "n_discriminable": n_disc,
                "mean_prior": float(self.prior[..., c][self.valid[..., c]].mean())
                if n_valid
                else None,
            }
        return out

    def _channel_mean(self, key: str) -> float | None:
        values = [v[key] for v in self.channel_summary().values() if v[key] is not None]
        return float(np.mean(values)) if values else None

    @property
    def diffraction_fraction(self) -> float | None:
        """Mean over channels (with valid cells) of the paper's fraction."""
        return self._channel_mean("diffraction_fraction")

    @property
    def discriminable_fraction(self) -> float | None:
        """Mean over channels of the fraction among discriminable cells."""
        return self._channel_mean("discriminable_fraction")

    @property
    def mean_prior(self) -> float | None:
        """Mean prior over all valid cells of all channels."""
        return float(self.prior[self.valid].mean()) if self.valid.any() else None

    @property
    def channel_agreement(self) -> float | None:
        """Share of the cells valid in all channels where all agree on ``|N| < threshold``."""
        all_valid = self.valid.all(axis=-1)
        if not all_valid.any():
            return None
        below = np.abs(self.N) < self.threshold
        agree = below.all(axis=-1) | ~below.any(axis=-1)
        return float(agree[all_valid].mean())

    @property
    def n_diffraction_cells(self) -> int:
        """See :func:`n_diffraction_cells`."""
        return n_diffraction_cells(self)

    def to_json(self) -> dict:
        """The DESIGN §8 ``dettest`` keys, plus settings and the counts of DESIGN §4."""
        return {
            "source": self.name,
            "threshold": self.threshold,
            "prior": self.prior_kind,
            "tau": self.tau,
            "pi_min": self.pi_min,
            "min_discriminability": self.min_discriminability,
            "channels": self.channel_summary(),
            "diffraction_fraction": self.diffraction_fraction,
            "discriminable_fraction": self.discriminable_fraction,
            "mean_prior": self.mean_prior,
            "channel_agreement": self.channel_agreement,
            "n_diffraction_cells": self.n_diffraction_cells,
            "auto_includes_diffraction": auto_includes_diffraction(self),
            "reference_fit": None if self.reference is None else self.reference.to_json(),
        }

    def save_map(self, path) -> None:
        """Write the maps as an ``.npz`` holding exactly :data:`MAP_ARRAYS`, atomically."""
        arrays: dict[str, Any] = {name: np.asarray(getattr(self, name)) for name in MAP_ARRAYS}
        with atomic_path(path) as tmp, open(tmp, "wb") as fh:
            np.savez(fh, **arrays)


def n_diffraction_cells(result: DetTest) -> int:
    """Number of (θh, θd) cells with π > 0.9 and Δ > 0.3 in at least one valid channel.

    A cell is counted once, whichever channels show it (a diffraction lobe exists if it
    shapes any channel). This is DESIGN §4's count for ``auto`` and §7's "too small".
    """
    strong = result.valid & (result.prior > AUTO_MIN_PRIOR)
    return int((strong.any(axis=-1) & (result.delta > AUTO_MIN_DELTA)).sum())


def auto_includes_diffraction(result: DetTest) -> bool:
    """DESIGN §4: ``auto`` includes diffraction iff ``n_diffraction_cells ≥ 200``."""
    return n_diffraction_cells(result) >= AUTO_MIN_CELLS


# ---- the test ---------------------------------------------------------------------------------


def check_settings(
    *,
    threshold: float = DEFAULT_THRESHOLD,
    prior: str = "ratio",
    min_discriminability: float = DEFAULT_MIN_DISCRIMINABILITY,
    tau: float = DEFAULT_TAU,
    pi_min: float = DEFAULT_PI_MIN,
) -> None:
    """Validate the settings of :func:`run_dettest`; :class:`BadInput` names the first bad one."""
    if not (np.isfinite(threshold) and 0.0 < threshold <= 1.0):
        raise BadInput(f"threshold must be in (0, 1], got {threshold!r}")
    if prior not in PRIORS:
        raise BadInput(f"unknown prior {prior!r}; use one of {', '.join(PRIORS)}")
    if not (np.isfinite(min_discriminability) and 0.0 <= min_discriminability <= 1.0):
        raise BadInput(f"min_discriminability must be in [0, 1], got {min_discriminability!r}")
    if not (np.isfinite(tau) and tau >= 0.0):
        raise BadInput(f"tau must be >= 0, got {tau!r}")
    if not (np.isfinite(pi_min) and 0.0 <= pi_min < 0.5):
        raise BadInput(f"pi_min must be in [0, 0.5), got {pi_min!r}")


def run_dettest(
    reduced: Reduced,
    *,
    threshold: float = DEFAULT_THRESHOLD,
    prior: str = "ratio",
    min_discriminability: float = DEFAULT_MIN_DISCRIMINABILITY,
    tau: float = DEFAULT_TAU,
    pi_min: float = DEFAULT_PI_MIN,
    name: str = "",
) -> DetTest:
    """Run the derivative test on φd-reduced data.

    Parameters
    ----------
    reduced : Reduced
        The data; the test differentiates ``reduced.y`` and propagates ``reduced.sigma_y``.
    threshold : float
        ``|N|`` below which the paper calls a cell diffraction (its figure uses 0.01).
    prior : {"ratio", "threshold"}
        The likelihood ratio of DESIGN §5 (default) or the paper's hard rule.
    min_discriminability : float
        Δ_min of ``discriminable_fraction``.
    tau : float
        Model spread beyond noise added to σ_N in the likelihood ratio.
    pi_min : float
        Clipping bound of the prior.
    name : str
        Source name carried into the result.

    Returns
    -------
    DetTest

    Raises
    ------
    BadInput
        Settings out of range, or arrays of the wrong shape.
    """
    check_settings(
        threshold=threshold,
        prior=prior,
        min_discriminability=min_discriminability,
        tau=tau,
        pi_min=pi_min,
    )
    shape = (reduced.theta_h.size, reduced.theta_d.size, len(CHANNELS))
    if reduced.y.shape != shape or reduced.valid.shape != shape:
        raise BadInput(f"reduced data must be {shape}, got {reduced.y.shape}")
    y = np.where(reduced.valid, reduced.y, 0.0)
    sigma_y = np.where(reduced.valid, reduced.sigma_y, 0.0)
    if not (np.isfinite(y).all() and np.isfinite(sigma_y).all()):
        raise BadInput(f"{name or 'reduced data'}: y or sigma_y is not finite in a valid cell")

    # Cells whose values may enter a stencil.
    cut = np.radians(reduced.settings.get("theta_d_cut_deg", 80.0))
    covered = reduced.full[..., None] | (reduced.count == reduced.phi_d.size)
    usable = reduced.valid & covered & (reduced.theta_d < cut)[None, :, None]
    stencil = build_stencil(reduced.theta_h, reduced.theta_d, usable)

    # Gradient, its noise, and the flat-gradient mask.
    g_h, g_d = stencil.gradient(y)
    var_h, var_d, cov = stencil.gradient_covariance(sigma_y)
    g2 = g_h**2 + g_d**2
    # Angle noise squared: the gradient's largest noise variance (in any direction) over |g|².
    # Not only the noise across g: where g is mostly noise along itself (θh → 0, where
    # ∂θh = ∂u / (π u) amplifies the noise), the true gradient may point anywhere.
    var_max = 0.5 * (var_h + var_d) + np.sqrt(0.25 * (var_h - var_d) ** 2 + cov**2)
    s2 = np.divide(var_max, g2, out=np.full(g2.shape, np.inf), where=g2 > 0.0)
    steep = (np.sqrt(g2) > FLAT_FLOOR) & (s2 < MAX_ANGLE_NOISE**2)
    stencil = stencil.with_mask(steep)
    valid = stencil.valid

    n = stencil.normalised(g_h, g_d)
    s2 = np.where(valid, s2, 0.0)
    sigma_n = np.sqrt((1.0 - n**2) * s2 + 0.5 * n**2 * s2**2)
    sigma_n = np.where(valid, np.minimum(sigma_n, 1.0), 0.0)

    fit = fit_specular(reduced, usable)
    n_s = specular_reference(stencil, fit)
    if prior == "ratio":
        pi = ratio_prior(n, n_s, np.sqrt(sigma_n**2 + tau**2), pi_min=pi_min)
    else:
        pi = threshold_prior(n, threshold, pi_min=pi_min)
    pi = np.where(valid, pi, 0.5)

    return DetTest(
        theta_h=np.asarray(reduced.theta_h, dtype=float).copy(),
        theta_d=np.asarray(reduced.theta_d, dtype=float).copy(),
        N=n,
        sigma_N=sigma_n,
        delta=discriminability(reduced.theta_h, reduced.theta_d),
        prior=pi,
        N_S=n_s,
        valid=valid,
        log_rho=y,
        measured=np.asarray(reduced.valid, dtype=bool).copy(),
        stencil=stencil,
        reference=fit,
        threshold=float(threshold),
        prior_kind=prior,
        min_discriminability=float(min_discriminability),
        tau=float(tau),
        pi_min=float(pi_min),
        name=name,
    )
