"""Spectral modes (DESIGN §3): effective wavelengths and band weight tables.

``effective``: one wavelength per channel, chosen from :data:`EFFECTIVE_WAVELENGTHS`.
``bands:N``: channel c = Σ_j w_c(λ_j) ρ(λ_j) / Σ_j w_c(λ_j) over N wavelengths uniform in
380-780 nm. The (3, N) weight tables were computed once with colour-science by
``scripts/make_spectral_tables.py`` and ship as ``bayesbrdf/physics/data/bands_N.csv``; this
module only reads them (numpy only, no colour import).

MERL's camera sensitivities are not published: every wavelength here is an assumption. The
default sensitivity set is colour-science's ``Nikon 5100 (NPL)`` camera times CIE D65 (see the
table headers for the exact recipe).
"""

import functools
from importlib import resources

import numpy as np
import numpy.typing as npt

from bayesbrdf.physics.model import BAND_COUNTS, DEFAULT_WAVELENGTHS

__all__ = [
    "BAND_RANGE_NM",
    "EFFECTIVE_WAVELENGTHS",
    "band_centroids",
    "band_weights",
    "channel_centroids",
    "normalised_band_weights",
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


def spectral_nodes(mode: str) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Wavelength nodes and per-channel weights of a non-effective spectral mode.

    Channel c of a spectral lobe is ``weights[c] @ lobe(wavelengths)``: every evaluation path
    (plans, :mod:`bayesbrdf.physics.lobes`, the wavelength test's figures) integrates over
    these nodes, so a new mode needs only a new branch here.

    Parameters
    ----------
    mode : str
        ``"bands:N"`` (see :func:`~bayesbrdf.physics.model.parse_spectral`).

    Returns
    -------
    wavelengths_um : numpy.ndarray
        (N,) nodes in µm.
    weights : numpy.ndarray
        (3, N) >= 0, each row summing to 1.

    Raises
    ------
    ValueError
        For ``"effective"`` (one wavelength per channel, no nodes) or an unknown mode.
    """
    from bayesbrdf.physics.model import parse_spectral

    kind, n = parse_spectral(mode)
    if kind == "bands":
        return band_weights(n)[0], normalised_band_weights(n)
    raise ValueError(f"spectral mode {mode!r} has no wavelength nodes")


def channel_centroids(mode: str) -> npt.NDArray[np.float64]:
    """One wavelength per channel of a non-effective mode: Σ λ w_c over its nodes, µm, (3,)."""
    wl, w = spectral_nodes(mode)
    return w @ wl
