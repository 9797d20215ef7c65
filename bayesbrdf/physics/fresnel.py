"""Fresnel reflectance (DESIGN §2.3); the argument is cos θd = i·h.

Three forms plus ``none``: Schlick's approximation with a per-channel F0, the exact
unpolarised dielectric formula with a real index η, and the exact unpolarised conductor formula
with a complex index n + ik. :func:`metal_ior` interpolates the n, k tables shipped in
``bayesbrdf/physics/data`` (Mitsuba's measured data; see ``ior_*.csv`` headers).

All functions broadcast and return values in [0, 1] for physical input; cos θd <= 0 is treated
as grazing (cos θd = 0).
"""

import functools
from collections.abc import Callable
from importlib import resources

import numpy as np
from numpy.typing import ArrayLike

from bayesbrdf.core.errors import BadInput
from bayesbrdf.physics.model import METALS

__all__ = [
    "FRESNEL_FORMS",
    "FRESNEL_PARAMETERS",
    "fresnel_conductor",
    "fresnel_dielectric",
    "fresnel_none",
    "fresnel_schlick",
    "metal_ior",
    "metal_table",
]


def fresnel_schlick(cos_d: ArrayLike, f0: ArrayLike) -> np.ndarray:
    """Schlick's approximation ``F0 + (1 − F0)(1 − cos θd)⁵``.

    Parameters
    ----------
    cos_d : array_like
        cos θd.
    f0 : array_like
        Reflectance at normal incidence, in [0, 1] (e.g. per channel, broadcast by the caller).

    Returns
    -------
    numpy.ndarray
    """
    c: np.ndarray = np.clip(np.asarray(cos_d, dtype=float), 0.0, 1.0)
    f0 = np.asarray(f0, dtype=float)
    return f0 + (1.0 - f0) * (1.0 - c) ** 5


def fresnel_dielectric(cos_d: ArrayLike, eta: ArrayLike) -> np.ndarray:
    """Exact unpolarised Fresnel reflectance of a dielectric with relative index η >= 1.

    ``g = sqrt(η² + c² − 1)``,
    ``F = ½ ((g − c)/(g + c))² (1 + ((c (g + c) − 1)/(c (g − c) + 1))²)``.

    Parameters
    ----------
    cos_d : array_like
        cos θd.
    eta : array_like
        Relative index of refraction. For η < 1 (seen from the denser side) total internal
        reflection gives F = 1 beyond the critical angle.

    Returns
    -------
    numpy.ndarray
        F in [0, 1]; 1 at grazing incidence (0 when η = 1 exactly, a matched interface).
    """
    c = np.clip(np.asarray(cos_d, dtype=float), 0.0, 1.0)
    eta = np.asarray(eta, dtype=float)
    g2 = eta * eta + c * c - 1.0
    tir = g2 <= 0.0
    g = np.sqrt(np.maximum(g2, 0.0))
    gpc = g + c
    gpc_safe = np.where(gpc > 0.0, gpc, 1.0)
    r = (g - c) / gpc_safe
    q = (c * gpc - 1.0) / (c * (g - c) + 1.0)
    f = 0.5 * r * r * (1.0 + q * q)
    # g + c = 0 only for η = 1 at grazing: a matched interface reflects nothing.
    f = np.where(gpc > 0.0, f, 0.0)
    return np.clip(np.where(tir & (eta < 1.0), 1.0, f), 0.0, 1.0)


def fresnel_conductor(cos_d: ArrayLike, n: ArrayLike, k: ArrayLike) -> np.ndarray:
    """Exact unpolarised Fresnel reflectance ``(Rs + Rp) / 2`` of a conductor n + ik.

    With ``N = n + ik``, ``s² = 1 − c²`` and ``w = sqrt(N² − s²)`` (principal complex root):
    ``Rs = |(c − w)/(c + w)|²`` and ``Rp = |(N² c − w)/(N² c + w)|²``. At normal incidence
    ``F = ((n − 1)² + k²)/((n + 1)² + k²)``. Complex arithmetic keeps it accurate for k ≫ n.

    Parameters
    ----------
    cos_d : array_like
        cos θd.
    n, k : array_like
        Real and imaginary parts of the complex index (n > 0, k >= 0).

    Returns
    -------
    numpy.ndarray
        F in [0, 1]; 1 at grazing incidence (0 for the matched case n = 1, k = 0).
    """
    c = np.clip(np.asarray(cos_d, dtype=float), 0.0, 1.0)
    eta = np.asarray(n, dtype=float) + 1j * np.asarray(k, dtype=float)
    eta2 = eta * eta
    w = np.sqrt(eta2 - (1.0 - c * c))
    rs_den = c + w
    rp_den = eta2 * c + w
    ok = (np.abs(rs_den) > 0.0) & (np.abs(rp_den) > 0.0)
    rs = np.abs((c - w) / np.where(ok, rs_den, 1.0)) ** 2
    rp = np.abs((eta2 * c - w) / np.where(ok, rp_den, 1.0)) ** 2
    return np.clip(np.where(ok, 0.5 * (rs + rp), 0.0), 0.0, 1.0)


def fresnel_none(cos_d: ArrayLike) -> np.ndarray:
    """No Fresnel factor: ones of the shape of ``cos_d``."""
    return np.ones_like(np.asarray(cos_d, dtype=float))


#: name -> ``F(cos_d, *per_form_arguments)``.
FRESNEL_FORMS: dict[str, Callable[..., np.ndarray]] = {
    "schlick": fresnel_schlick,
    "dielectric": fresnel_dielectric,
    "conductor": fresnel_conductor,
    "none": fresnel_none,
}

#: name -> the per-form arguments after cos_d, by their parameter names (DESIGN §2.6;
#: ``_c`` stands for the channel suffix _R, _G, _B).
FRESNEL_PARAMETERS: dict[str, tuple[str, ...]] = {
    "schlick": ("F0_c",),
    "dielectric": ("eta",),
    "conductor": ("n_c", "k_c"),
    "none": (),
}


@functools.cache
def metal_table(metal: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The shipped complex-index table of a metal.

    Parameters
    ----------
    metal : {"Au", "Ag", "Al", "Cu"}

    Returns
    -------
    wavelengths_um, n, k : numpy.ndarray
        Read-only arrays, wavelengths increasing, in µm.
    """
    if metal not in METALS:
        raise BadInput(f"unknown metal {metal!r}; valid: {', '.join(METALS)}")
    path = resources.files("bayesbrdf.physics") / "data" / f"ior_{metal}.csv"
    with path.open() as fh:
        table = np.loadtxt(fh, delimiter=",", comments="#", ndmin=2)
    wl = table[:, 0] / 1000.0
    out = (wl, table[:, 1], table[:, 2])
    for a in out:
        a.setflags(write=False)
    return out


def metal_ior(metal: str, wavelengths_um: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """Complex index n, k of a metal, linearly interpolated in the shipped tables.

    Parameters
    ----------
    metal : {"Au", "Ag", "Al", "Cu"}
    wavelengths_um : array_like
        Wavelengths in µm, inside the table's range (about 0.30-0.89 µm).

    Returns
    -------
    n, k : numpy.ndarray
        Of the shape of ``wavelengths_um``.

    Raises
    ------
    BadInput
        For an unknown metal or a wavelength outside the table.
    """
    wl, n, k = metal_table(metal)
    lam = np.asarray(wavelengths_um, dtype=float)
    if not np.all((lam >= wl[0]) & (lam <= wl[-1])):
        raise BadInput(
            f"wavelengths {np.ravel(lam).tolist()} µm outside the {metal} n,k table "
            f"({wl[0]:.4f}-{wl[-1]:.4f} µm); choose wavelengths inside it"
        )
    return np.interp(lam, wl, n), np.interp(lam, wl, k)
