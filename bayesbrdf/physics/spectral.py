"""Spectral modes (DESIGN §3): effective wavelengths, band weight tables, Gauss rules.

``effective``: one wavelength per channel, chosen from :data:`EFFECTIVE_WAVELENGTHS`.
``bands:N``: channel c = Σ_j w_c(λ_j) ρ(λ_j) / Σ_j w_c(λ_j) over N wavelengths uniform in
380-780 nm. ``quadrature:N``: channel c = Σ_k W_ck ρ(λ_ck) over N nodes of its own, the
N-point Gauss rule in λ of channel c's weight on the 1 nm grid (the accuracy benchmark's
reference, :func:`bayesbrdf.bench.exact.fine_band_weights`): exact for polynomials of degree
<= 2N − 1 in λ, and for the 2015 diffraction lobe within 2e-5 in log ρ from N = 3
(:func:`quadrature_rule`). The tables were computed once with colour-science by
``scripts/make_spectral_tables.py`` and ship as ``bayesbrdf/physics/data/bands_N.csv`` and
``quadrature.csv``; this module only reads them (numpy only, no colour import).

MERL's camera sensitivities are not published: every wavelength here is an assumption. The
default sensitivity set is colour-science's ``Nikon 5100 (NPL)`` camera times CIE D65 (see the
table headers for the exact recipe).
"""

import functools
from importlib import resources

import numpy as np
import numpy.typing as npt

from bayesbrdf.physics.model import BAND_COUNTS, DEFAULT_WAVELENGTHS, QUADRATURE_COUNTS

__all__ = [
    "BAND_RANGE_NM",
    "EFFECTIVE_WAVELENGTHS",
    "band_centroids",
    "band_weights",
    "channel_centroids",
    "normalised_band_weights",
    "quadrature_rule",
    "spectral_nodes",
]

#: Effective wavelengths (λR, λG, λB) in µm, by preset name.
#:
#: - ``stiles-burch``: the Stiles & Burch (1955) primaries used by bsdfbenchmark/bbm's
#:   re-implementation of the 2017 model (the default).
#: - ``srgb-cmf-centroid``: centroids Σ λ |c̄(λ)| / Σ |c̄(λ)| of the linear-sRGB colour matching
#:   functions (CIE 1931 2° CMFs times colour-science's XYZ -> sRGB matrix), 380-780 nm, 1 nm.
#: - ``d65-weighted``: centroids of the positive part of the same CMFs times CIE D65.
#:
#: The last two were computed with colour-science 0.4.7 by ``scripts/make_spectral_tables.py``
#: (it prints them) and are rounded to 0.1 nm.
EFFECTIVE_WAVELENGTHS: dict[str, tuple[float, float, float]] = {
    "stiles-burch": DEFAULT_WAVELENGTHS,
    "srgb-cmf-centroid": (0.5835, 0.5380, 0.4632),
    "d65-weighted": (0.6002, 0.5391, 0.4534),
}

#: Wavelength range of the band tables, nm.
BAND_RANGE_NM = (380.0, 780.0)


def _check_n(n: int) -> None:
    if n not in BAND_COUNTS:
        raise ValueError(f"no band table for N = {n}; available: {BAND_COUNTS}")


@functools.cache
def _load(n: int) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    _check_n(n)
    path = resources.files("bayesbrdf.physics") / "data" / f"bands_{n}.csv"
    with path.open() as fh:
        table = np.loadtxt(fh, delimiter=",", comments="#", ndmin=2)
    wl = table[:, 0] / 1000.0
    w = np.ascontiguousarray(table[:, 1:4].T)
    for a in (wl, w):
        a.setflags(write=False)
    return wl, w


def band_weights(n: int) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Wavelengths and non-negative channel weights of ``bands:n``.

    Parameters
    ----------
    n : {9, 41, 81}
        Number of wavelengths, uniform in 380-780 nm.

    Returns
    -------
    wavelengths_um : numpy.ndarray
        (n,) in µm (read-only).
    weights : numpy.ndarray
        (3, n) >= 0, rows R, G, B (read-only); each row sums to 1.
    """
    return _load(n)


def normalised_band_weights(n: int) -> npt.NDArray[np.float64]:
    """The (3, n) weights divided by their row sums, so channel c = weights[c] @ ρ(λ)."""
    _, w = _load(n)
    return w / w.sum(axis=1, keepdims=True)


def band_centroids(n: int) -> npt.NDArray[np.float64]:
    """Centroid wavelength Σ λ w_c / Σ w_c of each channel of ``bands:n``, µm, shape (3,).

    Where one wavelength per channel is needed in bands mode (λ ratios, the common λ_G of
    ``diffraction-achromatic``, a conductor without spectral tables), these are used.
    """
    wl, w = _load(n)
    return (w * wl).sum(axis=1) / w.sum(axis=1)


@functools.cache
def _load_quadrature() -> npt.NDArray[np.float64]:
    path = resources.files("bayesbrdf.physics") / "data" / "quadrature.csv"
    with path.open() as fh:
        return np.loadtxt(fh, delimiter=",", comments="#", ndmin=2)


@functools.cache
def quadrature_rule(n: int) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Per-channel Gauss nodes and weights of ``quadrature:n``.

    Row c is the n-point Gauss rule, in the variable λ, of channel c's spectral weight
    w_c(λ) ∝ S_c(λ) D65(λ) on the 1 nm grid 380-780 nm (``Nikon 5100 (NPL)`` sensitivities,
    the measure of :func:`bayesbrdf.bench.exact.fine_band_weights`): Σ_k W_ck p(λ_ck) equals
    Σ_j w_c(λ_j) p(λ_j) for every polynomial p of degree <= 2n − 1. For the 2015 lobe
    (1 + b² x²/λ²)^(−(c+1)/2) with b in 0.1-20 µm, c in 1.05-6 and x in 0-2 the worst
    |Δ log| against the 1 nm sum is 3e-3, 2e-5 and 1e-7 for n = 2, 3, 4 (``bands:81``: 4e-4);
    with the factor λ⁻⁴ of ``rayleigh-rice`` 7e-3, 3e-4, 1e-5. A metal's tabulated n, k are
    not smooth in λ: its band-averaged Fresnel factor converges slowly (worst 3e-2 at n = 3,
    6e-3 at n = 6, against 4e-4 for ``bands:81``).

    Parameters
    ----------
    n : {1, 2, 3, 4, 5, 6}
        Nodes per channel (:data:`~bayesbrdf.physics.model.QUADRATURE_COUNTS`). With n = 1 the
        node is the channel's centroid (:func:`band_centroids`).

    Returns
    -------
    wavelengths_um : numpy.ndarray
        (3, n) increasing nodes per channel, µm (read-only).
    weights : numpy.ndarray
        (3, n) > 0, each row summing to 1 (read-only).

    Raises
    ------
    ValueError
        For n outside :data:`~bayesbrdf.physics.model.QUADRATURE_COUNTS`.

    References
    ----------
    G. H. Golub and J. H. Welsch, "Calculation of Gauss quadrature rules", Math. Comp. 23
    (1969) 221-230.
    """
    if n not in QUADRATURE_COUNTS:
        raise ValueError(f"no quadrature rule for N = {n}; available: {QUADRATURE_COUNTS}")
    table = _load_quadrature()
    rows = table[table[:, 0] == n]
    wl = np.empty((3, n))
    w = np.empty((3, n))
    for c in range(3):
        mine = rows[rows[:, 1] == c]
        if mine.shape[0] != n:
            raise ValueError(f"quadrature.csv: {mine.shape[0]} nodes for N = {n}, channel {c}")
        wl[c], w[c] = mine[:, 2] / 1000.0, mine[:, 3]
    for a in (wl, w):
        a.setflags(write=False)
    return wl, w


@functools.cache
def _quadrature_nodes(n: int) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """The union (3n,) of the channels' nodes and the block (3, 3n) weight matrix."""
    wl, w = quadrature_rule(n)
    block = np.zeros((3, 3 * n))
    for c in range(3):
        block[c, c * n : (c + 1) * n] = w[c]
    flat = np.ascontiguousarray(wl.reshape(-1))
    for a in (flat, block):
        a.setflags(write=False)
    return flat, block


def spectral_nodes(mode: str) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Wavelength nodes and per-channel weights of a non-effective spectral mode.

    Channel c of a spectral lobe is ``weights[c] @ lobe(wavelengths)``: every evaluation path
    (plans, :mod:`bayesbrdf.physics.lobes`, the wavelength test's figures) integrates over
    these nodes, so a new mode needs only a new branch here.

    Parameters
    ----------
    mode : str
        ``"bands:N"`` or ``"quadrature:N"`` (see
        :func:`~bayesbrdf.physics.model.parse_spectral`).

    Returns
    -------
    wavelengths_um : numpy.ndarray
        (M,) nodes in µm: the N band wavelengths (M = N), or the union of the channels' own
        Gauss nodes (:func:`quadrature_rule`), R's then G's then B's (M = 3N).
    weights : numpy.ndarray
        (3, M) >= 0, each row summing to 1; for ``quadrature:N`` block diagonal, zero at the
        other channels' nodes.

    Raises
    ------
    ValueError
        For ``"effective"`` (one wavelength per channel, no nodes) or an unknown mode.
    """
    from bayesbrdf.physics.model import parse_spectral

    kind, n = parse_spectral(mode)
    if kind == "bands":
        return band_weights(n)[0], normalised_band_weights(n)
    if kind == "quadrature":
        return _quadrature_nodes(n)
    raise ValueError(f"spectral mode {mode!r} has no wavelength nodes")


def channel_centroids(mode: str) -> npt.NDArray[np.float64]:
    """One wavelength per channel of a non-effective mode: Σ λ w_c over its nodes, µm, (3,)."""
    wl, w = spectral_nodes(mode)
    return w @ wl
