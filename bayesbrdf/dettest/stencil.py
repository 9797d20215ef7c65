"""The finite-difference stencil of the derivative test, on the real MERL grid (DESIGN §5).

Gradients of ``log ρ`` by second-order finite differences: in ``u = sqrt(θh/(π/2))`` (uniform on
the MERL grid; ``∂θh = ∂u / (π u)``) and in the real θd angles; central differences where both
neighbours are usable, one-sided three-point differences next to a masked cell or an edge,
masked otherwise. :func:`discriminability` is ``Δ = sin θh sin θd / |t|``, the most the test can
see in a cell.
"""

import functools
from dataclasses import dataclass, replace

import numpy as np

__all__ = ["FLAT_FLOOR", "MAX_ANGLE_NOISE", "Stencil", "build_stencil", "discriminability"]

#: |∇ log ρ| (per radian) at or below which a cell is flat whatever the noise.
FLAT_FLOOR = 1e-8
#: Angle noise of the gradient direction (radians) above which a cell is flat (lost in noise).
MAX_ANGLE_NOISE = 1.0 / 3.0
_OFFSETS = (-2, -1, 0, 1, 2)
#: Three-point stencils by preference: central, forward, backward (offsets along the axis).
_STENCILS = ((-1, 0, 1), (0, 1, 2), (-2, -1, 0))
_TINY = 1e-12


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
