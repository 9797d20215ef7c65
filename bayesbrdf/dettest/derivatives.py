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

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from bayesbrdf.core.atomic import atomic_path
from bayesbrdf.core.errors import BadInput
from bayesbrdf.core.table import CHANNELS
from bayesbrdf.dettest.priors import DEFAULT_PI_MIN, PRIORS, ratio_prior, threshold_prior
from bayesbrdf.dettest.specular import SpecularFit, fit_specular, specular_reference
from bayesbrdf.dettest.stencil import (
    FLAT_FLOOR,
    MAX_ANGLE_NOISE,
    Stencil,
    build_stencil,
    discriminability,
)
from bayesbrdf.reduction import Reduced

__all__ = [
    "AUTO_MIN_CELLS",
    "AUTO_MIN_DELTA",
    "AUTO_MIN_PRIOR",
    "DEFAULT_MIN_DISCRIMINABILITY",
    "DEFAULT_TAU",
    "DEFAULT_THRESHOLD",
    "MAP_ARRAYS",
    "DetTest",
    "auto_includes_diffraction",
    "check_settings",
    "n_diffraction_cells",
    "compute_dettest",
]

DEFAULT_THRESHOLD = 0.01
DEFAULT_MIN_DISCRIMINABILITY = 0.1
DEFAULT_TAU = 0.02
#: DESIGN §4: ``auto`` includes diffraction with at least this many cells ...
AUTO_MIN_CELLS = 237
#: ... whose prior exceeds this ...
AUTO_MIN_PRIOR = 0.9
#: ... and whose discriminability exceeds this. The three numbers are the operating point of
#: ``bayesbrdf bench inclusion`` (results/inclusion_roc.json, docs/validation.md): the highest
#: true-positive rate (0.71) whose false-positive rate is <= 5 % for materials without a lobe
#: generated with GGX, Beckmann, two GGX lobes or 81-band spectra. The rule before it
#: (200 cells, Δ > 0.3) flagged 27.5 % of the Beckmann and 57.5 % of the two-lobe materials
#: without any lobe.
AUTO_MIN_DELTA = 0.5
#: Names of the arrays :meth:`DetTest.save_map` writes, in order.
MAP_ARRAYS = ("theta_h", "theta_d", "N", "sigma_N", "delta", "prior", "N_S", "valid")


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
    """Number of (θh, θd) cells with π > 0.9 and Δ > 0.5 in at least one valid channel.

    A cell is counted once, whichever channels show it (a diffraction lobe exists if it
    shapes any channel). This is DESIGN §4's count for ``auto`` and §7's "too small".
    """
    strong = result.valid & (result.prior > AUTO_MIN_PRIOR)
    return int((strong.any(axis=-1) & (result.delta > AUTO_MIN_DELTA)).sum())


def auto_includes_diffraction(result: DetTest) -> bool:
    """DESIGN §4: ``auto`` includes diffraction iff ``n_diffraction_cells ≥ 237``."""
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
    """Validate the settings of :func:`compute_dettest`; the error names the first bad one."""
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


def compute_dettest(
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
