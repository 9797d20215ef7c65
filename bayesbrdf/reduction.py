"""Reduction of a BRDF table over φd, and raw-bin subsamples (DESIGN §1.4).

Per (θh, θd, channel) the reduction keeps the mean of the valid φd bins, the φd variance of
``log(ρ + ε)`` (real φd structure plus noise: used for masking), the count and the list of
valid bins. The measurement noise comes from the mirror bins instead: for an isotropic BRDF,
reciprocity (φd → φd + π) and mirror symmetry (φd → −φd) make bins k and 179 − k equal in
expectation, so ``d = log(ρ_k + ε) − log(ρ_{179−k} + ε)`` is noise alone and ``d²/2`` is an
unbiased estimate of the per-bin noise variance.
"""

from dataclasses import dataclass, field

import numpy as np

from bayesbrdf.core.errors import BadInput
from bayesbrdf.core.table import N_PHI_D, N_THETA_D, N_THETA_H, BRDFTable
from bayesbrdf.io.merl import check_convention, horizon_mask
from bayesbrdf.physics.geometry import bin_angles

__all__ = [
    "DEFAULT_EPS",
    "SHRINK_N0",
    "RawSample",
    "Reduced",
    "reduce_table",
    "subsample_raw",
]

#: ε of y = log(ρ̄ + ε), in 1/sr (DESIGN §6).
DEFAULT_EPS = 1e-4
#: Prior weight, in mirror pairs, of the channel's pooled noise variance in a cell's estimate.
SHRINK_N0 = 10
#: Tolerance of the θd cut in degrees (lower-edge angles such as 80° are not exact in binary).
_CUT_TOL_DEG = 1e-9
_GRID = (N_THETA_H, N_THETA_D, N_PHI_D)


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
        The settings used: ``eps``, ``min_count``, ``var_quantile``, ``theta_d_cut_deg``,
        ``exclude_partial``, ``n0``, ``convention`` and ``var_threshold`` (per channel, the
        variance quantile the mask applied).
    n_pairs : numpy.ndarray or None
        (90, 90, 3) int, number of mirror pairs (k, 179 - k) with both bins valid; a channel
        whose valid cells hold no pair has ``noise_level`` 0, meaning unknown.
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
    n_pairs: np.ndarray | None = None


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


def _check_table(table: BRDFTable) -> tuple[np.ndarray, np.ndarray]:
    shape = (*_GRID, 3)
    if table.values.shape != shape or table.mask.shape != shape:
        raise BadInput(f"{table.name}: table shape {table.values.shape}, expected {shape}")
    mask = np.asarray(table.mask, dtype=bool)
    values = np.where(mask, table.values, 0.0)
    with np.errstate(invalid="ignore"):
        n_bad = int(np.count_nonzero(mask & ~(np.isfinite(values) & (values >= 0.0))))
    if n_bad:
        raise BadInput(
            f"{table.name}: {n_bad} valid values are negative or non-finite; mask them first"
        )
    return values, mask


def reduce_table(
    table: BRDFTable,
    *,
    eps: float = DEFAULT_EPS,
    min_count: int = 4,
    var_quantile: float = 0.99,
    theta_d_cut_deg: float = 80.0,
    exclude_partial: bool = False,
) -> Reduced:
    """Reduce a table over φd.

    Parameters
    ----------
    table : BRDFTable
        The source table; its convention gives the cell angles.
    eps : float
        ε of ``y = log(mean + eps)`` and of the log values, 1/sr; > 0.
    min_count : int
        Cells with fewer valid φd bins are not ``valid``.
    var_quantile : float
        In (0, 1]: per channel, cells whose φd variance exceeds this quantile (over the cells
        with at least ``min_count`` bins) are not ``valid``.
    theta_d_cut_deg : float
        Cells with θd at or above this angle (degrees) are not ``valid``.
    exclude_partial : bool
        Also drop cells that are only partly measurable (not ``full``).

    Returns
    -------
    Reduced
        See :class:`Reduced`. ``var`` is the population variance (divided by ``count``).
        ``settings["var_threshold"]`` is inf for a channel with no eligible cell.

        Noise model: per cell, ``s²_cell`` is the mean of ``d²/2`` over its ``n_pairs``
        mirror pairs; the channel's pool ``s²_pool`` is the mean of
        ``d²/2`` over all pairs of its ``valid`` cells (``noise_level = sqrt(s²_pool)``);
        ``sigma_bin² = (n_pairs s²_cell + n0 s²_pool) / (n_pairs + n0)`` with
        ``n0 = SHRINK_N0 = 10`` (a cell with few pairs leans on the pool);
        ``sigma_y = sigma_bin / sqrt(count)``. Cells with no valid bin hold zeros.

    Raises
    ------
    BadInput
        Settings out of range, or valid values that are negative or non-finite.
    """
    if not (np.isfinite(eps) and eps > 0.0):
        raise BadInput(f"eps must be a positive number, got {eps!r}")
    if int(min_count) != min_count or min_count < 1:
        raise BadInput(f"min_count must be an integer >= 1, got {min_count!r}")
    if not 0.0 < var_quantile <= 1.0:
        raise BadInput(f"var_quantile must be in (0, 1], got {var_quantile!r}")
    check_convention(table.convention)
    values, mask = _check_table(table)
    theta_h, theta_d, phi_d = bin_angles(table.convention)

    # Per-cell moments over the valid φd bins (axis 2); masked entries contribute 0.
    count = np.count_nonzero(mask, axis=2)
    n = np.maximum(count, 1)
    has = count > 0
    mean = values.sum(axis=2) / n
    y = np.where(has, np.log(mean + eps), 0.0)
    logv = np.where(mask, np.log(values + eps), 0.0)
    log_mean = logv.sum(axis=2) / n
    dev = np.where(mask, logv - log_mean[:, :, None, :], 0.0)
    var = np.einsum("ijkc,ijkc->ijc", dev, dev) / n

    # Masks.
    full = horizon_mask(table.convention).all(axis=2)
    valid = count >= min_count
    thresholds = []
    for c in range(valid.shape[-1]):
        sel = valid[..., c]
        thr = float(np.quantile(var[..., c][sel], var_quantile)) if sel.any() else np.inf
        thresholds.append(thr)
        valid[..., c] &= var[..., c] <= thr
    valid &= (np.degrees(theta_d) < theta_d_cut_deg - _CUT_TOL_DEG)[None, :, None]
    if exclude_partial:
        valid &= full[..., None]

    # Mirror-bin noise: bin k (< 90) against bin 179 - k.
    half = N_PHI_D // 2
    pair = mask[:, :, :half] & mask[:, :, : half - 1 : -1]
    d = np.where(pair, logv[:, :, :half] - logv[:, :, : half - 1 : -1], 0.0)
    n_pairs = np.count_nonzero(pair, axis=2)
    sum_half_d2 = 0.5 * np.einsum("ijkc,ijkc->ijc", d, d)
    s2_cell = sum_half_d2 / np.maximum(n_pairs, 1)
    pooled_pairs = np.where(valid, n_pairs, 0).sum(axis=(0, 1))
    pooled_sum = np.where(valid, sum_half_d2, 0.0).sum(axis=(0, 1))
    s2_pool = pooled_sum / np.maximum(pooled_pairs, 1)
    noise_level = np.sqrt(s2_pool)
    s2_bin = (n_pairs * s2_cell + SHRINK_N0 * s2_pool) / (n_pairs + SHRINK_N0)
    sigma_bin = np.where(has, np.sqrt(s2_bin), 0.0)
    sigma_y = sigma_bin / np.sqrt(n)

    settings = {
        "eps": float(eps),
        "min_count": int(min_count),
        "var_quantile": float(var_quantile),
        "theta_d_cut_deg": float(theta_d_cut_deg),
        "exclude_partial": bool(exclude_partial),
        "n0": SHRINK_N0,
        "convention": table.convention,
        "var_threshold": thresholds,
    }
    return Reduced(
        theta_h=theta_h,
        theta_d=theta_d,
        phi_d=phi_d,
        mean=np.where(has, mean, 0.0),
        y=y,
        var=var,
        count=count,
        bins=mask.copy(),
        sigma_bin=sigma_bin,
        sigma_y=sigma_y,
        noise_level=noise_level,
        valid=valid,
        full=full,
        eps=float(eps),
        settings=settings,
        n_pairs=n_pairs,
    )


def subsample_raw(table: BRDFTable, fraction: float, *, seed: int | None) -> RawSample:
    """A random subsample of the raw bins, without replacement.

    Parameters
    ----------
    table : BRDFTable
        The source table.
    fraction : float
        In (0, 1]: share of the candidate bins (valid in at least one channel) to keep;
        at least one bin is kept when there is any candidate.
    seed : int or None
        Seed of ``numpy.random.default_rng``; the same seed gives the same sample.

    Returns
    -------
    RawSample
        Bins sorted by flat index, with their angles in the table's convention.
    """
    if not 0.0 < fraction <= 1.0:
        raise BadInput(f"fraction must be in (0, 1], got {fraction!r}")
    check_convention(table.convention)
    values, mask = _check_table(table)
    candidates = np.flatnonzero(mask.any(axis=-1))
    n = min(candidates.size, max(1, round(fraction * candidates.size))) if candidates.size else 0
    rng = np.random.default_rng(seed)
    picked = np.sort(rng.choice(candidates, size=n, replace=False))
    ih, jd, kp = np.unravel_index(picked, _GRID)
    theta_h, theta_d, phi_d = bin_angles(table.convention)
    return RawSample(
        index=np.stack([ih, jd, kp], axis=1).astype(np.intp),
        theta_h=theta_h[ih],
        theta_d=theta_d[jd],
        phi_d=phi_d[kp],
        values=values[ih, jd, kp],
        mask=mask[ih, jd, kp],
    )
