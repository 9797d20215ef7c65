"""Where a fitted model misses the data: residual maps by region of the (θh, θd) grid.

A model's posterior predictive residuals, standardized or in log ρ, summarised over four
regions: the cells where the derivative test finds diffraction (DESIGN §4), the specular
peak, grazing angles and the rest. The wavelength test (:mod:`bayesbrdf.wavelength`, DESIGN §7)
gates its verdicts on them (``model-inadequate``, ``misfit-exceeds-contrast``), and
:func:`bayesbrdf.plots.wavelength.plot_residual_map` draws them.
"""

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from bayesbrdf.dettest.derivatives import AUTO_MIN_DELTA, AUTO_MIN_PRIOR, DetTest
from bayesbrdf.fitting import FitOutput

__all__ = [
    "GRAZING_DEG",
    "REGIONS",
    "RESIDUAL_DRAWS",
    "SPECULAR_PEAK_DEG",
    "ResidualMap",
    "diffraction_cells",
    "region_masks",
    "residual_map",
    "residual_summary",
    "smooth_misfit",
]

#: The specular-peak region: θh below this (degrees). With the MERL θh mapping (90° (i/90)²)
#: that is the first 30 θh rows; it holds a GGX lobe down to half its peak for α up to ~0.27
#: (half maximum at θh ≈ 0.64 α).
SPECULAR_PEAK_DEG = 10.0
#: The grazing region: θd above this (degrees), up to the reduction's θd cut.
GRAZING_DEG = 70.0
#: The residual regions, in the order cells are assigned to them: a (cell, channel) belongs to
#: the first that claims it.
REGIONS = ("diffraction", "specular", "grazing", "rest")
_RGB = ("R", "G", "B")


def diffraction_cells(det: DetTest) -> np.ndarray:
    """(90, 90, 3) bool: cells where diffraction shapes channel c (DESIGN §4's π, Δ; valid).

    The per-channel version of :func:`bayesbrdf.dettest.derivatives.n_diffraction_cells`' cells.
    """
    return det.valid & (det.prior > AUTO_MIN_PRIOR) & (det.delta > AUTO_MIN_DELTA)[..., None]


def region_masks(det: DetTest) -> dict[str, np.ndarray]:
    """(90, 90, 3) bool per region of :data:`REGIONS`: where each (cell, channel) belongs.

    ``diffraction``: the diffraction-shaped cells of channel c (:func:`diffraction_cells`);
    ``specular``: θh < :data:`SPECULAR_PEAK_DEG`; ``grazing``: θd > :data:`GRAZING_DEG`;
    ``rest``: the others. A (cell, channel) goes to the first region that claims it, so the
    regions partition the grid.
    """
    diff = diffraction_cells(det)
    th = np.degrees(np.asarray(det.theta_h, dtype=float))[:, None, None]
    td = np.degrees(np.asarray(det.theta_d, dtype=float))[None, :, None]
    shape = diff.shape
    spec = np.broadcast_to(th < SPECULAR_PEAK_DEG, shape) & ~diff
    graz = np.broadcast_to(td > GRAZING_DEG, shape) & ~diff & ~spec
    rest = ~(diff | spec | graz)
    return {"diffraction": diff, "specular": spec, "grazing": graz, "rest": rest}


def residual_summary(
    z: np.ndarray, observed: np.ndarray, regions: Mapping[str, np.ndarray]
) -> dict:
    """Mean and rms standardized residual per region and channel (and all channels pooled).

    Parameters
    ----------
    z : numpy.ndarray
        (90, 90, 3) standardized residuals (NaN where nothing is observed), e.g.
        :attr:`bayesbrdf.prediction.Predictive.z`.
    observed : numpy.ndarray
        (90, 90, 3) bool, where ``z`` exists.
    regions : mapping
        Region -> (90, 90, 3) bool (:func:`region_masks`).

    Returns
    -------
    dict
        Region -> ``{"R", "G", "B", "all"}`` -> ``{n, mean, rms}``; ``mean`` and ``rms`` are
        None where the region has no observation in that channel.
    """
    z = np.asarray(z, dtype=float)
    observed = np.asarray(observed, dtype=bool)
    out: dict = {}
    for name, mask in regions.items():
        sel = np.asarray(mask, dtype=bool) & observed
        row = {}
        for c, ch in enumerate((*_RGB, "all")):
            v = z[sel] if ch == "all" else z[..., c][sel[..., c]]
            v = v[np.isfinite(v)]
            row[ch] = {
                "n": int(v.size),
                "mean": float(v.mean()) if v.size else None,
                "rms": float(np.sqrt(np.mean(v * v))) if v.size else None,
            }
        out[name] = row
    return out


@dataclass
class ResidualMap:
    """What :func:`bayesbrdf.plots.wavelength.plot_residual_map` draws for one hypothesis.

    Attributes
    ----------
    name : str
        Source name.
    hypothesis : str
        The hypothesis whose residuals these are (the best by ELPD).
    theta_h, theta_d : numpy.ndarray
        (90,) cell angles, radians.
    z : numpy.ndarray
        (90, 90, 3) standardized residual ``(y − m) / sqrt(E[σ0²] + s_noise²)`` with m the
        posterior-mean model log ρ̄ (NaN where nothing is observed).
    r : numpy.ndarray
        (90, 90, 3) raw residual ``y − m`` in log ρ (NaN where nothing is observed).
    regions : dict
        Region -> (90, 90, 3) bool (:func:`region_masks`).
    summary : dict
        :func:`residual_summary` of ``z``.
    """

    name: str
    hypothesis: str
    theta_h: np.ndarray
    theta_d: np.ndarray
    z: np.ndarray = field(repr=False)
    r: np.ndarray = field(repr=False)
    regions: dict = field(repr=False)
    summary: dict = field(repr=False)


#: Posterior draws averaged into the posterior-mean model of the residuals.
RESIDUAL_DRAWS = 32


def residual_map(
    fit: FitOutput, hypothesis: str, name: str, *, n_draws: int = RESIDUAL_DRAWS, seed: int = 0
) -> ResidualMap:
    """Standardized posterior predictive residuals of a fit, by region.

    The residual of observation i is ``z_i = (y_i − m_i) / s_i`` with ``m_i`` the posterior
    mean over ``n_draws`` draws of the model's ``log(ρ̄ + ε)`` and ``s_i = sqrt(E[σ0²] +
    s_noise,i²)`` the predictive sd of the likelihood at the posterior mean of σ0²
    (:func:`bayesbrdf.prediction.reduced_predictive`). For a correct model z has mean ≈ 0
    and rms ≈ 1 in every region. σ0 is fitted to the residuals of all ~20,000 observations,
    so a misfit spread everywhere raises σ0 and keeps the rms near 1; a misfit concentrated
    on a few hundred diffraction-shaped cells leaves their rms well above 1 — which is what
    ``model-inadequate`` looks for (:data:`bayesbrdf.wavelength.MAX_RMS_Z_DIFFRACTION`).

    Parameters
    ----------
    fit : FitOutput
    hypothesis : str
        Its name, for the figure.
    name : str
        The source.
    n_draws : int
        Posterior draws averaged.
    seed : int
        Seed of the draw selection.

    Returns
    -------
    ResidualMap
    """
    from bayesbrdf.prediction import reduced_predictive

    pred = reduced_predictive(fit.run, fit.reduced, n_draws=n_draws, seed=seed)
    regions = region_masks(fit.dettest)
    return ResidualMap(
        name=name,
        hypothesis=hypothesis,
        theta_h=pred.theta_h,
        theta_d=pred.theta_d,
        z=pred.z,
        r=np.where(pred.observed, pred.y - pred.m, np.nan),
        regions=regions,
        summary=residual_summary(pred.z, pred.observed, regions),
    )


def smooth_misfit(r: np.ndarray, mask: np.ndarray) -> dict:
    """The smooth part of a residual field over a set of cells, in log ρ.

    White noise differs between neighbouring cells; a misfit of the model's shape barely
    does. The noise variance is estimated as half the mean squared difference of ``r``
    between cells adjacent in θh or θd (same channel, both in ``mask``), and the smooth
    misfit is ``sqrt(max(rms² − noise², 0))``, rms the root mean square of ``r`` over the
    mask (not centred: a constant offset is misfit). On a correct model it is near 0 whatever
    the noise; on the nbrdf reconstructions, whose tables are smooth, it is nearly the whole
    residual. Without a pair of adjacent cells the noise cannot be separated and the whole
    rms counts as misfit.

    Parameters
    ----------
    r : numpy.ndarray
        (90, 90, 3) residual ``y − m`` (NaN where nothing is observed), e.g.
        :attr:`ResidualMap.r`.
    mask : numpy.ndarray
        (90, 90, 3) bool, the cells to summarise.

    Returns
    -------
    dict
        ``{n, rms, noise, smooth}``; the last three are None when no cell is selected.

    Examples
    --------
    >>> import numpy as np
    >>> from bayesbrdf.residuals import smooth_misfit
    >>> r = np.random.default_rng(0).normal(0.0, 0.02, (90, 90, 3)) + 0.1
    >>> s = smooth_misfit(r, np.ones((90, 90, 3), dtype=bool))
    >>> round(s["smooth"], 2), round(s["noise"], 2)
    (0.1, 0.02)
    """
    r = np.asarray(r, dtype=float)
    sel = np.asarray(mask, dtype=bool) & np.isfinite(r)
    v = r[sel]
    if not v.size:
        return {"n": 0, "rms": None, "noise": None, "smooth": None}
    rms2 = float(np.mean(v * v))
    d = [
        np.diff(r, axis=axis)[sel[:-1] & sel[1:] if axis == 0 else sel[:, :-1] & sel[:, 1:]]
        for axis in (0, 1)
    ]
    d2 = np.concatenate(d) ** 2
    noise2 = min(0.5 * float(np.mean(d2)), rms2) if d2.size else 0.0
    return {
        "n": int(v.size),
        "rms": math.sqrt(rms2),
        "noise": math.sqrt(noise2) if d2.size else None,
        "smooth": math.sqrt(rms2 - noise2),
    }
