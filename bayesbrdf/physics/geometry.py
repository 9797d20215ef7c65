"""Half/difference angles (Rusinkiewicz 1998) and the MERL grid (DESIGN §1.1-§1.2).

Directions point away from the surface; the normal is (0, 0, 1). ``h = normalize(i + o)``
and ``d`` is ``i`` in the frame where ``h`` is the pole.
"""

import numpy as np
from numpy.typing import ArrayLike

from bayesbrdf.core.table import N_PHI_D, N_THETA_D, N_THETA_H

__all__ = [
    "CONVENTIONS",
    "bin_angles",
    "both_above_horizon",
    "cos_theta_io",
    "half_diff_to_io",
    "io_to_half_diff",
    "merl_indices",
    "phi_d_index",
    "theta_d_index",
    "theta_h_index",
]

HALF_PI = 0.5 * np.pi
CONVENTIONS = ("centre", "lower")


def _rotate_y(v: np.ndarray, angle: np.ndarray) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    return np.stack([c * x + s * z, y, -s * x + c * z], axis=-1)


def _rotate_z(v: np.ndarray, angle: np.ndarray) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    return np.stack([c * x - s * y, s * x + c * y, z], axis=-1)


def _spherical(theta: np.ndarray, phi: np.ndarray) -> np.ndarray:
    st = np.sin(theta)
    return np.stack([st * np.cos(phi), st * np.sin(phi), np.cos(theta)], axis=-1)


def half_diff_to_io(
    theta_h: ArrayLike, theta_d: ArrayLike, phi_d: ArrayLike, phi_h: ArrayLike = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """Incoming and outgoing unit vectors from half/difference angles.

    Parameters
    ----------
    theta_h, theta_d, phi_d : array_like
        Half and difference angles in radians (broadcast together).
    phi_h : array_like, optional
        Azimuth of the half vector; irrelevant for isotropic BRDFs.

    Returns
    -------
    wi, wo : numpy.ndarray
        Unit vectors of shape ``broadcast_shape + (3,)``.
    """
    theta_h, theta_d, phi_d, phi_h = np.broadcast_arrays(
        *(np.asarray(a, dtype=float) for a in (theta_h, theta_d, phi_d, phi_h))
    )
    d = _spherical(theta_d, phi_d)
    wi = _rotate_z(_rotate_y(d, theta_h), phi_h)
    h = _spherical(theta_h, phi_h)
    wo = 2.0 * np.sum(wi * h, axis=-1, keepdims=True) * h - wi
    return wi, wo


def io_to_half_diff(
    wi: ArrayLike, wo: ArrayLike
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Half/difference angles of direction pairs.

    Parameters
    ----------
    wi, wo : array_like
        Unit vectors, shape ``(..., 3)``.

    Returns
    -------
    theta_h, phi_h, theta_d, phi_d : numpy.ndarray
        Radians; ``phi_d`` in [-pi, pi).
    """
    wi, wo = np.asarray(wi, dtype=float), np.asarray(wo, dtype=float)
    h = wi + wo
    h = h / np.linalg.norm(h, axis=-1, keepdims=True)
    theta_h = np.arccos(np.clip(h[..., 2], -1.0, 1.0))
    phi_h = np.arctan2(h[..., 1], h[..., 0])
    d = _rotate_y(_rotate_z(wi, -phi_h), -theta_h)
    theta_d = np.arccos(np.clip(d[..., 2], -1.0, 1.0))
    phi_d = np.arctan2(d[..., 1], d[..., 0])
    return theta_h, phi_h, theta_d, phi_d


def cos_theta_io(
    theta_h: ArrayLike, theta_d: ArrayLike, phi_d: ArrayLike
) -> tuple[np.ndarray, np.ndarray]:
    """Closed forms of cos θi and cos θo (DESIGN §1.2)."""
    a = np.cos(theta_h) * np.cos(theta_d)
    b = np.sin(theta_h) * np.sin(theta_d) * np.cos(phi_d)
    return a - b, a + b


def both_above_horizon(theta_h: ArrayLike, theta_d: ArrayLike, phi_d: ArrayLike) -> np.ndarray:
    """True where both directions are strictly above the horizon."""
    cos_i, cos_o = cos_theta_io(theta_h, theta_d, phi_d)
    return (cos_i > 0.0) & (cos_o > 0.0)


def bin_angles(convention: str = "centre") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Angles of the MERL bins, in radians.

    Parameters
    ----------
    convention : {"centre", "lower"}
        ``"centre"``: centres in index space (ALTA's convention, the default);
        ``"lower"``: lower bin edges (what MERL's reader inverts).

    Returns
    -------
    theta_h : (90,) ndarray
    theta_d : (90,) ndarray
    phi_d : (180,) ndarray
    """
    if convention not in CONVENTIONS:
        raise ValueError(f"unknown bin convention {convention!r}; use one of {CONVENTIONS}")
    off = 0.5 if convention == "centre" else 0.0
    theta_h = HALF_PI * ((np.arange(N_THETA_H) + off) / N_THETA_H) ** 2
    theta_d = (np.arange(N_THETA_D) + off) * HALF_PI / N_THETA_D
    phi_d = (np.arange(N_PHI_D) + off) * np.pi / N_PHI_D
    return theta_h, theta_d, phi_d


def theta_h_index(theta_h: ArrayLike) -> np.ndarray:
    """MERL's θh index: ``floor(90 sqrt(θh / (π/2)))``, 0 for θh <= 0, clamped to [0, 89]."""
    t = np.asarray(theta_h, dtype=float)
    x: np.ndarray = np.sqrt(np.maximum(t, 0.0) / HALF_PI) * N_THETA_H
    return np.clip(np.floor(x), 0, N_THETA_H - 1).astype(np.intp)


def theta_d_index(theta_d: ArrayLike) -> np.ndarray:
    """MERL's θd index: ``floor(θd / (π/2) · 90)``, clamped to [0, 89]."""
    t = np.asarray(theta_d, dtype=float)
    return np.clip(np.floor(t / HALF_PI * N_THETA_D), 0, N_THETA_D - 1).astype(np.intp)


def phi_d_index(phi_d: ArrayLike) -> np.ndarray:
    """MERL's φd index: ``floor(φd / π · 180)`` after ``φd += π`` where φd < 0, clamped."""
    p = np.asarray(phi_d, dtype=float)
    p = np.where(p < 0.0, p + np.pi, p)
    return np.clip(np.floor(p / np.pi * N_PHI_D), 0, N_PHI_D - 1).astype(np.intp)


def merl_indices(wi: ArrayLike, wo: ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """MERL table indices ``(i_theta_h, i_theta_d, i_phi_d)`` of direction pairs."""
    theta_h, _, theta_d, phi_d = io_to_half_diff(wi, wo)
    return theta_h_index(theta_h), theta_d_index(theta_d), phi_d_index(phi_d)
