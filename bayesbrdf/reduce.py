"""Reduction of a BRDF table over φd, and raw-bin subsamples (DESIGN §1.4)."""

from dataclasses import dataclass, field

import numpy as np

__all__ = ["DEFAULT_EPS", "RawSample", "Reduced"]

#: ε of y = log(ρ̄ + ε), in 1/sr (DESIGN §6).
DEFAULT_EPS = 1e-4


@dataclass(frozen=True, eq=False)
class Reduced:
    """A BRDF table reduced over φd, per (θh, θd, channel).

    All arrays are finite everywhere; where a cell has no valid bin its entries are 0 and
    ``valid`` is False.

    Attributes
    ----------
    theta_h, theta_d : numpy.ndarray
        (90,) cell angles in radians, in the table's bin convention.
    phi_d : numpy.ndarray
        (180,) φd bin angles in radians.
    mean : numpy.ndarray
        (90, 90, 3) mean of ρ over the cell's valid φd bins, 1/sr.
    y : numpy.ndarray
        (90, 90, 3) ``log(mean + eps)``: what the likelihood and the derivative test use.
    var : numpy.ndarray
        (90, 90, 3) variance across φd of ``log(ρ + eps)`` (real φd structure plus noise;
        used for masking, not as noise).
    count : numpy.ndarray
        (90, 90, 3) int, number of valid φd bins.
    bins : numpy.ndarray
        (90, 90, 180, 3) bool, which φd bins are valid (models average over the same bins).
    sigma_bin : numpy.ndarray
        (90, 90, 3) per-bin measurement noise of ``log(ρ + eps)`` from the mirror bins
        k and 179 - k, shrunk toward the channel's pooled value.
    sigma_y : numpy.ndarray
        (90, 90, 3) measurement-noise standard deviation of ``y`` (``sigma_bin / sqrt(count)``).
    noise_level : numpy.ndarray
        (3,) pooled per-bin noise of ``log(ρ + eps)`` per channel, from the mirror bins.
    valid : numpy.ndarray
        (90, 90, 3) bool, cells kept after the masks (count, variance quantile, θd cut,
        optionally partial cells).
    full : numpy.ndarray
        (90, 90) bool, cells whose every φd bin has both directions above the horizon.
    eps : float
        The ε of ``y``.
    settings : dict
        The masking settings used.
    """

    theta_h: np.ndarray
    theta_d: np.ndarray
    phi_d: np.ndarray
    mean: np.ndarray
    y: np.ndarray
    var: np.ndarray
    count: np.ndarray
    bins: np.ndarray
    sigma_bin: np.ndarray
    sigma_y: np.ndarray
    noise_level: np.ndarray
    valid: np.ndarray
    full: np.ndarray
    eps: float = DEFAULT_EPS
    settings: dict = field(default_factory=dict)


@dataclass(frozen=True, eq=False)
class RawSample:
    """A random subsample of valid raw bins with their exact geometry.

    Attributes
    ----------
    index : numpy.ndarray
        (n, 3) int, ``(i_theta_h, i_theta_d, i_phi_d)`` of each bin.
    theta_h, theta_d, phi_d : numpy.ndarray
        (n,) angles of the bins, radians (the table's convention).
    values : numpy.ndarray
        (n, 3) ρ in 1/sr.
    mask : numpy.ndarray
        (n, 3) bool, valid per channel.
    """

    index: np.ndarray
    theta_h: np.ndarray
    theta_d: np.ndarray
    phi_d: np.ndarray
    values: np.ndarray
    mask: np.ndarray
