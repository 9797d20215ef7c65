"""Is the wavelength dependence of S(f) consistent across R, G, B? (DESIGN §7).

Three hypotheses, fitted to the same data with the same base model and the same priors for
every parameter they share, differing only in the diffraction effect:

- ``H_lambda`` (effect ``diffraction``): one PSD ``(psd_A, psd_b, psd_c)`` seen at
  f_c = x/λ_c, x = 2 sin θh cos θd (the 2015 paper's eq. 3);
- ``H_0`` (``diffraction-achromatic``): the same PSD at f = x/λ_G in every channel;
- ``H_free`` (``diffraction-free``): ``psd_A_c``, ``psd_b_c``, ``psd_c_c`` per channel, still
  evaluated at f_c = x/λ_c.

They are compared by PSIS-LOO on the reduced data y (the dominance prior is not part of the
``log_likelihood`` group): the ELPD of each with its SE, and every paired difference
``a - b`` with ``dse = sqrt(n) * std(elpd_a,i - elpd_b,i)`` over the n shared observations.
The verdict (:func:`decide`) follows DESIGN §7 with margin 2 dse, and is
given only where the diagnostics allow it: every hypothesis converged, a reliable LOO estimate
for each, H_free not clearly below a model it nests, enough diffraction-dominated cells (and,
with free channel amplitudes, the knee in range); otherwise it is ``inconclusive``, with
machine-readable reasons and what the ELPD alone would have said (``elpd_verdict``).

Ratios. ``diffraction-free`` evaluates channel c's lobe at f_c = x/λ_c with its own b_c, so
``S_c = A_c (1 + b_c² x²/λ_c²)^(-(c_c+1)/2)``. H_λ has ``b_c = b`` in every channel:
``b_R/b_G = b_B/b_G = 1``. H_0 evaluates every channel at x/λ_G, i.e.
``b_c/λ_c = b/λ_G``: ``b_c = b λ_c/λ_G``, so ``b_R/b_G = λ_R/λ_G`` and ``b_B/b_G = λ_B/λ_G``
(1.226 and 0.844 with the default wavelengths). In ``bands:N`` mode H_free's lobes are
integrated over the bands while H_0 uses the G centroid for every channel; the H_0 values,
computed from the band centroids, are then approximate. With ``--free-wavelengths`` (H_λ
only: in H_0 and H_free the ratios λ_R/λ_G, λ_B/λ_G would be unidentified) H_λ predicts
``b_c = b λ_c/λ*_c`` with λ*_c the sampled wavelengths, i.e. ``b_R/b_G = (λ_R/λ_G) / r_R``
for the sampled ratio r_R = λ*_R/λ*_G, reported at r's posterior mean; r = 1 is H_0.

Knee. With ``channel_amplitudes="free"`` a free amplitude absorbs the λ^(c+1) of the PSD's
power-law tail (DESIGN §2.4) and only the position of the knee, b·f ≈ 1, tells H_λ from H_0.
:func:`knee_check` asks whether the 94 % HDI of the knee frequency 1/psd_b of H_λ and of H_0
lies inside the f range, in every channel, of the diffraction-dominated cells (the cells of
DESIGN §4's count: π > ``AUTO_MIN_PRIOR`` and Δ > ``AUTO_MIN_DELTA``); if not, the verdict is
``inconclusive``.

Starts. Quick fits of ~17 parameters from a few hundred prior draws can miss the mode, so the
hypotheses are fitted in the order H_λ, H_0, H_free, and each later fit gets the MAPs of the
earlier ones, mapped into its own parameters, as extra MAP candidates (H_free contains both
H_λ and H_0 exactly in effective mode; H_0's G channel equals H_λ's). A hypothesis therefore
never loses by a bad local optimum that another hypothesis has already escaped. (The seeds
compete with the prior draws for the ``n_map_starts`` local optimisations: a seed is optimised
only if it is among the best candidates.) H_free's per-channel lobes make its posterior
multi-modal channel by channel, where H_λ's and H_0's MAPs can be no help (on
wavelength-inconsistent both have no lobe at all): :func:`~bayesbrdf.fitting.fit_table` gives it
block restarts, one channel's parameters at a time. A fit of per-channel lobes on its own gets
``n_map_starts_free`` local optimisations (16); seeded here, H_free gets ``n_map_starts`` (4;
:func:`hypothesis_options`), which reach the same optimum as 16 (to 0.01 nats) on
wavelength-inconsistent at noise 0.1 for seeds 0–6 and on eight reconstructions, in half the
time (its largest single stage; docs/performance.md).
"""

import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from bayesbrdf.core.errors import BadInput, WorkFailed
from bayesbrdf.core.table import BRDFTable
from bayesbrdf.cv import DEFAULT_K, FOLD_STEPS, block_paired_difference, block_se, check_k
from bayesbrdf.dettest.derivatives import (
    AUTO_MIN_CELLS,
    AUTO_MIN_DELTA,
    AUTO_MIN_PRIOR,
    DetTest,
    n_diffraction_cells,
)
from bayesbrdf.fitting import FitOptions, FitOutput, fit_table
from bayesbrdf.physics.lobes import channel_wavelengths, f_coordinate
from bayesbrdf.physics.model import ModelSpec, parse_spectral
from bayesbrdf.physics.psd import psd_2015
from bayesbrdf.physics.spectral import spectral_nodes
from bayesbrdf.residuals import (
    RESIDUAL_DRAWS,
    ResidualMap,
    diffraction_cells,
    residual_map,
    smooth_misfit,
)

__all__ = [
    "CI_PROB",
    "CV_METHODS",
    "DSE_FACTOR",
    "EFFECT_OF",
    "HYPOTHESES",
    "MAX_MISFIT_TO_CONTRAST",
    "MAX_RMS_Z_DIFFRACTION",
    "NAMED_BY",
    "RATIO_TOLERANCE",
    "PAIRS",
    "QUICK_MAX_STEPS",
    "SUMMARY_FORMAT",
    "VERDICTS",
    "FigureData",
    "WavelengthResult",
    "check_wavelength_options",
    "cv_settings",
    "compare_hypotheses",
    "decide",
    "figure_data",
    "hypothesis_specs",
    "knee_check",
    "lobe_curves",
    "map_parameters",
    "misfit_excess",
    "misfit_ratio",
    "misfit_summary",
    "nested_below",
    "nesting_warnings",
    "paired_difference",
    "predicted_ratios",
    "ratio_disagreement",
    "ratio_summary",
    "wavelength_test",
    "with_specular",
]

HYPOTHESES = ("H_lambda", "H_0", "H_free")
#: The diffraction effect each hypothesis adds to the base model.
EFFECT_OF = {
    "H_lambda": "diffraction",
    "H_0": "diffraction-achromatic",
    "H_free": "diffraction-free",
}
VERDICTS = ("consistent", "wavelength-independent", "inconsistent", "inconclusive")
#: A difference is decisive when it exceeds this many standard errors of the paired difference.
DSE_FACTOR = 2.0
#: Probability of the reported HDIs.
CI_PROB = 0.94
#: Step cap per walker of each fit with ``--quick`` (``fit --quick`` uses 200): three fits.
QUICK_MAX_STEPS = 60
#: The pairs reported in ``delta``, as (a, b) for ``a - b``.
PAIRS = (("H_lambda", "H_0"), ("H_free", "H_lambda"), ("H_free", "H_0"))
#: ``cv=`` of :func:`wavelength_test`: ``auto`` (PSIS where every Pareto k is reliable for all
#: three hypotheses, blocked K-fold otherwise, unless a gate that does not depend on the
#: cross-validation already makes the verdict inconclusive), ``psis`` or ``kfold``
#: (:mod:`bayesbrdf.cv`).
CV_METHODS = ("auto", "psis", "kfold")
#: Format of the summary document: 2 added ``cv``, ``kfold``, ``cv_reliable``, the block
#: standard errors (``se_block``, ``dse_block``, ``dse_pointwise``; ``se``/``dse`` are now the
#: larger of the block and pointwise ones), ``elpd_diffraction``, ``delta_diffraction``,
#: ``residuals`` and the ``model-inadequate`` reason; 3 added ``misfit``,
#: ``misfit_to_contrast`` (of the ELPD's own verdict), ``max_misfit_to_contrast``, ``sigma0``
#: and the ``misfit-exceeds-contrast`` reason.
SUMMARY_FORMAT = 3
#: ``model-inadequate`` when the best hypothesis's rms standardized residual over the
#: diffraction-shaped cells exceeds this. Provisional (issue #20 item 4 will calibrate it):
#: a standardized residual of a correct model has rms ≈ 1; on 12 well-specified quick fits
#: (the true hypothesis of metal-diffraction, wavelength-free and wavelength-inconsistent at
#: noise 0.02 and 0.1, seeds 0 and 3, 60 steps) it was 0.79–1.00 (median 0.98), so 2 — a lobe
#: misfit on the cells that carry the question twice the noise the fit itself admits — is far
#: outside what a correct model gives. It does not see a misfit elsewhere: on two-GGX-lobe
#: truths fitted with one lobe the diffraction cells' rms was 0.66–0.90 while the specular
#: peak's was 1.55–1.86 (σ0 absorbs the peak's misfit).
MAX_RMS_Z_DIFFRACTION = 2.0
#: ``misfit-exceeds-contrast`` when the smooth misfit of the hypothesis a verdict names, over the
#: diffraction-shaped cells, exceeds this multiple of how far its prediction there lies from the
#: hypothesis the verdict rejects (:func:`misfit_summary`, DESIGN §7). At 1 the named model is
#: further from the data than from the alternative it rules out, so which of two wrong lobes is
#: less wrong decides the ELPD, not the wavelength law. Unlike ``model-inadequate`` it is in log ρ,
#: not in units of the fitted σ0, so a misfit that is large everywhere trips it too. Provisional
#: until the calibration under misspecification has run at scale.
MAX_MISFIT_TO_CONTRAST = 1.0
#: ``ratios-disagree`` compares H_free's b-ratio HDIs with the verdict's predictions; an HDI is
#: widened by this share of the prediction, the evaluation plan's accuracy budget (DESIGN §4).
RATIO_TOLERANCE = 1e-3
_RGB = ("R", "G", "B")
_CURVE_DRAWS = 400


# ---- hypotheses ---------------------------------------------------------------------------------


def hypothesis_specs(base: ModelSpec) -> dict[str, ModelSpec]:
    """The three models of DESIGN §7 built on ``base``.

    Parameters
    ----------
    base : ModelSpec
        The base model (e.g. ``lambert+ggx``) and its options. A §7 diffraction effect in it is
        replaced per hypothesis; ``channel_amplitudes`` applies to H_λ and H_0 (H_free has
        per-channel amplitudes anyway); ``free_wavelengths`` to H_λ only.

    Returns
    -------
    dict
        ``{"H_lambda": spec, "H_0": spec, "H_free": spec}``.

    Raises
    ------
    BadInput
        For ``rayleigh-rice``, ``two-scale`` or ``auto`` in the base model, a base without any
        other effect, or free wavelengths outside the ``effective`` spectral mode.
    """
    if base.diffraction in ("rayleigh-rice", "auto", "two-scale"):
        raise BadInput(
            f"the wavelength test adds the diffraction effect itself (H_λ, H_0, H_free; "
            f"two-scale is not one of them yet); give the base model without "
            f"{base.diffraction!r} (e.g. model='lambert+ggx')"
        )
    core = base.without(base.diffraction) if base.diffraction else base
    if not core.effects:
        raise BadInput("the wavelength test needs a base model, e.g. model='lambert+ggx'")
    if base.free_wavelengths and parse_spectral(base.spectral)[0] != "effective":
        raise BadInput(
            f"free_wavelengths=True needs spectral='effective', not {base.spectral!r}: in bands "
            "mode the wavelengths are the band tables'"
        )
    out = {}
    for h in HYPOTHESES:
        out[h] = _reparse(
            core,
            (*core.effects, EFFECT_OF[h]),
            free_wavelengths=core.free_wavelengths and h == "H_lambda",
        )
    return out


def _reparse(spec: ModelSpec, effects: Sequence[str], **overrides) -> ModelSpec:
    """``spec`` with other effects and every other option kept (validated by ``parse``)."""
    from dataclasses import fields

    options = {f.name: getattr(spec, f.name) for f in fields(spec) if f.name != "effects"}
    options["extra"] = dict(options.get("extra") or {})
    return ModelSpec.parse("+".join(effects), **(options | overrides))


def with_specular(base: ModelSpec, specular: str | None) -> ModelSpec:
    """``base`` with its specular lobe replaced by ``specular`` (issue #19 item 6).

    Parameters
    ----------
    base : ModelSpec
        The base model of the three hypotheses.
    specular : str or None
        One of :data:`bayesbrdf.physics.model.SPECULAR_EFFECTS` (read at call time), or None
        to keep ``base``'s. A base without a specular lobe gains one after ``lambert``.

    Returns
    -------
    ModelSpec

    Raises
    ------
    BadInput
        For a name that is not a specular effect of this version.

    Examples
    --------
    >>> with_specular(ModelSpec.parse("lambert+ggx"), "beckmann").name
    'lambert+beckmann'
    """
    from bayesbrdf.physics import model

    if specular is None:
        return base
    valid = tuple(model.SPECULAR_EFFECTS)
    if specular not in valid:
        raise BadInput(f"specular={specular!r}: not a specular lobe; valid: {', '.join(valid)}")
    effects = [e for e in base.effects if e not in valid]
    at = 1 if effects and effects[0] == "lambert" else 0
    effects.insert(at, specular)
    return _reparse(base, effects)


def cv_settings(cv: str | None, folds: int | None, *, quick: bool) -> tuple[str, int]:
    """The cross-validation a command asked for: ``(method, K)``, defaults filled in.

    Without ``cv``, ``auto``; but ``psis`` for a quick run that names no ``folds``: quick fits
    never converge, so their verdict is gated whatever K-fold refits would add. Without
    ``folds``, :data:`bayesbrdf.cv.DEFAULT_K`. Check the result with
    :func:`check_wavelength_options`.

    Examples
    --------
    >>> cv_settings(None, None, quick=True), cv_settings(None, 4, quick=True)
    (('psis', 10), ('auto', 4))
    """
    method = cv or ("psis" if quick and folds is None else "auto")
    return method, DEFAULT_K if folds is None else int(folds)


def check_wavelength_options(
    options: FitOptions, *, cv: str = "auto", k: int = DEFAULT_K, fold_steps: float = FOLD_STEPS
) -> None:
    """Refuse, before any data are read, what the wavelength test cannot compare.

    The mixture likelihood is refused. Its pointwise log-likelihood ``log(π_i N(y_i; m_diff)
    + (1 − π_i) N(y_i; m_spec))`` carries π_i, the derivative test's prior computed from the
    same data (y_i and its stencil neighbours). Cross-validation must score a held-out y_i with
    a density that does not depend on y_i; with π_i in it, PSIS-LOO and K-fold both score the
    data with weights made from themselves (and the density in y_i is no longer normalised).
    Scoring only the Gaussian component with π fixed would not help: π_i would still be the
    data's, and the component chosen by it is not the predictive density of the fitted model
    either. So the three hypotheses are compared with ``normal`` or ``student-t`` only.

    Parameters
    ----------
    options : FitOptions
        The fits' settings.
    cv : str
        One of :data:`CV_METHODS`.
    k : int
        Folds for K-fold (checked unless ``cv="psis"``).
    fold_steps : float
        Share of the full fit's steps a fold samples, in (0, 1].

    Raises
    ------
    BadInput
        One line: what, and how to fix it.
    """
    if options.likelihood == "mixture":
        raise BadInput(
            "likelihood='mixture' cannot be cross-validated: its π comes from the same data's "
            "derivative test, so LOO and K-fold would score the data with weights made from "
            "themselves; use likelihood='normal' or 'student-t' for the wavelength test"
        )
    if cv not in CV_METHODS:
        raise BadInput(f"cv={cv!r}: valid: {', '.join(CV_METHODS)}")
    if cv != "psis":
        check_k(k)
    if not 0.0 < fold_steps <= 1.0:
        raise BadInput(f"fold_steps={fold_steps!r}: must be in (0, 1]")


def _psd_channels(spec: ModelSpec, params: Mapping[str, float]) -> dict[str, np.ndarray]:
    """``A_c``, and ``b_c`` in H_free's parametrisation (lobe at x/λ_c, fixed λ_c), and ``c_c``."""
    d = spec.diffraction
    if d == "diffraction-free":
        return {
            k: np.array([params[f"{k}_{c}"] for c in _RGB]) for k in ("psd_A", "psd_b", "psd_c")
        }
    if spec.channel_amplitudes == "free":
        amp = np.array([params[f"psd_A_{c}"] for c in _RGB])
    else:
        amp = np.full(3, float(params["psd_A"]))
    fixed = channel_wavelengths(replace(spec, free_wavelengths=False), {})
    if d == "diffraction-achromatic":
        seen = np.full(3, fixed[1])
    else:
        seen = channel_wavelengths(spec, params)
    b = float(params["psd_b"]) * fixed / seen
    return {"psd_A": amp, "psd_b": b, "psd_c": np.full(3, float(params["psd_c"]))}


def map_parameters(
    params: Mapping[str, float], source: ModelSpec, target: ModelSpec
) -> dict[str, float]:
    """Parameters of ``source`` expressed in ``target``'s (the start candidates of the fits).

    Parameters
    ----------
    params : mapping
        Values of ``source.parameter_names`` (and ``sigma0``, copied).
    source, target : ModelSpec
        Two of the :func:`hypothesis_specs` models.

    Returns
    -------
    dict
        Values for ``target``: exact (the same lobe in every channel) from H_λ or H_0 to H_free
        in effective mode and from H_λ to H_0 in the G channel; otherwise the nearest
        counterpart (shared amplitude: geometric mean; the G channel's b and c).
    """
    psd = _psd_channels(source, params)
    out = {k: float(v) for k, v in params.items() if not k.startswith(("psd_", "lambda_"))}
    if target.diffraction == "diffraction-free":
        for key, values in psd.items():
            out.update({f"{key}_{c}": float(v) for c, v in zip(_RGB, values, strict=True)})
        return out
    if target.channel_amplitudes == "free":
        out.update({f"psd_A_{c}": float(v) for c, v in zip(_RGB, psd["psd_A"], strict=True)})
    else:
        out["psd_A"] = float(np.exp(np.mean(np.log(np.maximum(psd["psd_A"], 1e-300)))))
    out["psd_b"] = float(psd["psd_b"][1])  # the G channel is the same lobe in H_λ and H_0
    out["psd_c"] = float(psd["psd_c"][1])
    if target.free_wavelengths:
        lam = channel_wavelengths(replace(target, free_wavelengths=False), {})
        out["lambda_R_over_G"] = float(lam[0] / lam[1])
        out["lambda_B_over_G"] = float(lam[2] / lam[1])
    return out


# ---- comparison and verdict ---------------------------------------------------------------------


def paired_difference(elpd_a: np.ndarray, elpd_b: np.ndarray) -> tuple[float, float]:
    """ELPD difference ``a - b`` and its standard error from pointwise ELPDs.

    Parameters
    ----------
    elpd_a, elpd_b : numpy.ndarray
        (n,) pointwise LOO ELPDs of two models on the same n observations.

    Returns
    -------
    tuple of float
        ``(sum(a - b), sqrt(n) * std(a - b))`` (the standard deviation with ddof 0, as
        ``arviz_stats.compare`` computes its ``dse``).

    Raises
    ------
    ValueError
        For arrays of different shapes, empty arrays or non-finite values.
    """
    a, b = np.asarray(elpd_a, dtype=float), np.asarray(elpd_b, dtype=float)
    if a.shape != b.shape or a.ndim != 1 or a.size == 0:
        raise ValueError(f"pointwise ELPDs of shapes {a.shape} and {b.shape} cannot be paired")
    d = a - b
    if not np.all(np.isfinite(d)):
        raise ValueError("pointwise ELPD differences are not finite")
    return float(d.sum()), float(math.sqrt(d.size) * d.std())


def compare_hypotheses(
    elpd_i: Mapping[str, np.ndarray],
    groups: np.ndarray | None = None,
    subset: np.ndarray | None = None,
) -> dict:
    """ELPD with SE per hypothesis and the paired differences of :data:`PAIRS`.

    Parameters
    ----------
    elpd_i : mapping
        Hypothesis -> (n,) pointwise ELPD, every hypothesis of :data:`HYPOTHESES`.
    groups : numpy.ndarray, optional
        (n,) block label of each observation (:func:`bayesbrdf.cv.obs_blocks`): the SEs then
        also come from block sums (:func:`bayesbrdf.cv.block_paired_difference`), and ``se``
        and ``dse`` are the larger of the block and the pointwise ones, so that neither
        correlated residuals inside a block nor a small block sample by chance makes a
        difference look decisive.
    subset : numpy.ndarray, optional
        (n,) bool: compare over these observations only (e.g. the diffraction-shaped cells).

    Returns
    -------
    dict
        ``elpd`` -> hypothesis -> ``{elpd, se}`` (se = sqrt(n) std(elpd_i)) and ``delta`` ->
        ``"A-B"`` -> ``{delta, dse}``; with ``groups`` also ``se_pointwise``, ``se_block``,
        ``dse_pointwise``, ``dse_block``; with ``subset``, ``n_obs``.

    Raises
    ------
    ValueError
        For an empty subset or unpaired arrays (:func:`paired_difference`).
    """
    arrays = {h: np.asarray(elpd_i[h], dtype=float) for h in HYPOTHESES}
    g = None if groups is None else np.asarray(groups)
    if subset is not None:
        keep = np.asarray(subset, dtype=bool)
        arrays = {h: v[keep] for h, v in arrays.items()}
        g = None if g is None else g[keep]
    elpd = {}
    for h in HYPOTHESES:
        e = arrays[h]
        se = float(math.sqrt(e.size) * e.std()) if e.size else 0.0
        elpd[h] = {"elpd": float(e.sum()), "se": se}
        if g is not None:
            se_b = block_se(e, g)
            elpd[h].update(se=max(se, se_b), se_pointwise=se, se_block=se_b)
    delta = {}
    for a, b in PAIRS:
        d, dse = paired_difference(arrays[a], arrays[b])
        delta[f"{a}-{b}"] = {"delta": d, "dse": dse}
        if g is not None:
            _, dse_b = block_paired_difference(arrays[a], arrays[b], g)
            delta[f"{a}-{b}"].update(dse=max(dse, dse_b), dse_pointwise=dse, dse_block=dse_b)
    out: dict = {"elpd": elpd, "delta": delta}
    if subset is not None:
        out["n_obs"] = int(arrays[HYPOTHESES[0]].size)
    return out


def _diff(delta: Mapping[str, Mapping[str, float]], a: str, b: str) -> tuple[float, float]:
    """``(elpd_a - elpd_b, dse)`` from ``delta`` in either orientation."""
    if a == b:
        return 0.0, 0.0
    if f"{a}-{b}" in delta:
        v = delta[f"{a}-{b}"]
        return float(v["delta"]), float(v["dse"])
    v = delta[f"{b}-{a}"]
    return -float(v["delta"]), float(v["dse"])


def _reason(code: str, message: str, **extra: str) -> dict[str, str]:
    return {"code": code, "message": message, **extra}


def decide(
    elpd: Mapping[str, float],
    delta: Mapping[str, Mapping[str, float]],
    *,
    n_cells: int,
    knee_in_range: bool | None = None,
    converged: Mapping[str, bool] | None = None,
    loo_reliable: Mapping[str, bool] | None = None,
    nested_below: Sequence[str] = (),
    factor: float = DSE_FACTOR,
    min_cells: int = AUTO_MIN_CELLS,
    cv: str = "psis",
    rms_diffraction: float | None = None,
    max_rms: float = MAX_RMS_Z_DIFFRACTION,
    ratios: Mapping[str, Mapping[str, float]] | None = None,
    misfit: Mapping | None = None,
    max_misfit: float = MAX_MISFIT_TO_CONTRAST,
) -> tuple[str, list[dict[str, str]]]:
    """The verdict of DESIGN §7, gated on the diagnostics, and the reasons for it.

    The ELPD comparison gives a verdict only where the diagnostics allow one: every
    hypothesis converged, a reliable LOO estimate for each, H_free not below a model it nests,
    a large enough diffraction-dominated region and, with free channel amplitudes, the PSD's
    knee inside the observed f range, and a best hypothesis whose lobe fits the diffraction-shaped
    cells (rms standardized residual there at most ``max_rms``), and H_free's own b ratios in
    agreement with the verdict (``ratios``: they contain the predictions of the hypothesis the
    verdict names, or, for ``inconsistent``, exclude both). Otherwise the verdict is
    ``inconclusive`` and the reasons say why, with what the ELPD alone would have said.

    Parameters
    ----------
    elpd : mapping
        Hypothesis -> ELPD.
    delta : mapping
        ``"A-B"`` -> ``{delta, dse}`` for every pair (either orientation).
    n_cells : int
        The derivative test's count of diffraction-dominated cells (§4).
    knee_in_range : bool or None
        With free channel amplitudes, whether the observed f range contains the PSD's knee;
        None when the check does not apply.
    converged : mapping, optional
        Hypothesis -> whether its chains passed the convergence rule; None: not checked.
    loo_reliable : mapping, optional
        Hypothesis -> whether its predictive estimate is reliable: by PSIS-LOO, every Pareto
        k at or below the threshold; by K-fold, every fold's chains mixed
        (:data:`bayesbrdf.cv.FOLD_MAX_RHAT`). None: not checked.
    nested_below : sequence of str
        Hypotheses nested in H_free that H_free scores clearly below
        (:func:`nesting_warnings`).
    factor : float
        Decisive margin in paired standard errors.
    min_cells : int
        Smallest diffraction-dominated region that allows a definite verdict.
    cv : {"psis", "kfold"}
        Which estimate ``elpd`` and ``delta`` are (for the ``cv-unreliable`` message).
    rms_diffraction : float or None
        The best hypothesis's rms standardized residual over the diffraction-shaped cells
        (:func:`bayesbrdf.residuals.residual_summary`); None: not checked.
    max_rms : float
        Largest ``rms_diffraction`` that counts as an adequate fit.
    ratios : mapping, optional
        H_free's ``b_R/b_G`` and ``b_B/b_G`` (:func:`ratio_summary`: ``hdi_low``,
        ``hdi_high`` and the predictions ``H_lambda``, ``H_0``); None: not checked.
    misfit : mapping, optional
        :func:`misfit_summary` of the three fits; None: not checked.
    max_misfit : float
        Largest misfit-to-contrast ratio (:func:`misfit_excess`) that lets a verdict stand.

    Returns
    -------
    tuple
        ``(verdict, reasons)``: the verdict is one of :data:`VERDICTS`; each reason is a dict
        with a machine-readable ``code`` and a ``message``. The codes that make a verdict
        ``inconclusive`` are ``too-few-cells``, ``knee-not-observed``, ``not-converged:H``,
        ``cv-unreliable:H``, ``nesting-violated:H``, ``model-inadequate``,
        ``misfit-exceeds-contrast`` and ``ratios-disagree``; the last reason
        is always the ELPD comparison, ``elpd`` (the verdict stands) or ``elpd-alone``
        (gated), with the ELPD's own verdict under ``verdict``.

    Examples
    --------
    >>> from bayesbrdf.wavelength import decide
    >>> elpd = {"H_lambda": 1000.0, "H_0": 0.0, "H_free": 1000.0}
    >>> delta = {"H_lambda-H_0": {"delta": 1000.0, "dse": 10.0},
    ...          "H_free-H_lambda": {"delta": 0.0, "dse": 1.0},
    ...          "H_free-H_0": {"delta": 1000.0, "dse": 10.0}}
    >>> decide(elpd, delta, n_cells=500)[0]
    'consistent'
    >>> verdict, reasons = decide(elpd, delta, n_cells=500, converged={"H_lambda": True,
    ...                           "H_0": False, "H_free": True})
    >>> verdict, [r["code"] for r in reasons]
    ('inconclusive', ['not-converged:H_0', 'elpd-alone'])
    """
    best = max(HYPOTHESES, key=lambda h: elpd[h])

    def beats(a: str, b: str) -> bool:
        d, dse = _diff(delta, a, b)
        return d > factor * dse

    def near_best(h: str) -> bool:
        d, dse = _diff(delta, best, h)
        return d <= factor * dse

    gates = []
    if n_cells < min_cells:
        gates.append(
            _reason(
                "too-few-cells",
                f"diffraction-dominated region too small: {n_cells} cells with π > "
                f"{AUTO_MIN_PRIOR} and Δ > {AUTO_MIN_DELTA} (need {min_cells})",
            )
        )
    if knee_in_range is False:
        gates.append(
            _reason(
                "knee-not-observed",
                "with free channel amplitudes only the PSD's knee (b f ≈ 1) separates H_lambda "
                "from H_0, and the knee lies outside the observed f range",
            )
        )
    for h in HYPOTHESES:
        if converged is not None and not converged[h]:
            gates.append(
                _reason(
                    f"not-converged:{h}",
                    f"{h}'s chains did not converge (nested R-hat or bulk ESS): its ELPD is not "
                    "that of a posterior; fit longer (raise max_steps)",
                )
            )
    for h in HYPOTHESES:
        if loo_reliable is not None and not loo_reliable[h]:
            why = (
                "its K-fold refits did not mix (a fold's nested R-hat above its threshold)"
                if cv == "kfold"
                else "its PSIS-LOO is unreliable (Pareto k above its threshold)"
            )
            gates.append(
                _reason(
                    f"cv-unreliable:{h}",
                    f"{h}: {why}: its ELPD estimate cannot be trusted",
                )
            )
    for h in nested_below:
        gates.append(
            _reason(
                f"nesting-violated:{h}",
                f"H_free, which nests {h}, scores below it beyond its extra parameters: its "
                "chains missed its mode or LOO is off",
            )
        )
    if rms_diffraction is not None and not rms_diffraction <= max_rms:
        gates.append(
            _reason(
                "model-inadequate",
                f"the best hypothesis ({best}) misfits the diffraction-shaped cells: rms "
                f"standardized residual {rms_diffraction:.2f} there, above {max_rms:g}; the "
                "ELPD then compares misfits, not wavelength laws",
            )
        )
    if near_best("H_lambda") and beats("H_lambda", "H_0"):
        by_elpd = "consistent"
        why = f"H_lambda within {factor:g} dse of the best and ahead of H_0 by more than that"
    elif beats("H_0", "H_lambda") and near_best("H_0"):
        by_elpd = "wavelength-independent"
        why = f"H_0 ahead of H_lambda by more than {factor:g} dse and within {factor:g} of the best"
    elif beats("H_free", "H_lambda") and beats("H_free", "H_0"):
        by_elpd = "inconsistent"
        why = f"H_free ahead of both H_lambda and H_0 by more than {factor:g} dse"
    else:
        by_elpd = "inconclusive"
        why = f"no hypothesis decisive at {factor:g} dse"
    excess = None if misfit is None else misfit_excess(by_elpd, misfit, max_misfit)
    if excess:
        gates.append(_reason("misfit-exceeds-contrast", excess))
    disagree = None if ratios is None else ratio_disagreement(by_elpd, ratios)
    if disagree:
        gates.append(_reason("ratios-disagree", disagree))
    if gates:
        alone = _reason("elpd-alone", f"ELPD alone would say {by_elpd}: {why}", verdict=by_elpd)
        return "inconclusive", [*gates, alone]
    return by_elpd, [_reason("elpd", why, verdict=by_elpd)]


def ratio_disagreement(verdict: str, ratios: Mapping[str, Mapping[str, float]]) -> str | None:
    """Why H_free's b ratios contradict ``verdict``, or None when they do not.

    H_free nests both restricted hypotheses: H_λ is H_free with b_R/b_G = b_B/b_G = 1, H_0 is
    H_free with the ratios λ_R/λ_G and λ_B/λ_G. A verdict that names H_λ (``consistent``) or
    H_0 (``wavelength-independent``) should therefore find its predictions inside H_free's
    94 % HDIs of both ratios, and ``inconsistent`` should find each hypothesis excluded by at
    least one ratio. When the ELPD says otherwise, the ELPD difference rests on something
    other than the λ scaling of S(f) (typically a misfit the per-channel lobes absorb).
    Each HDI is widened by :data:`RATIO_TOLERANCE` of the prediction.

    Examples
    --------
    >>> r = {"b_R/b_G": {"hdi_low": 1.15, "hdi_high": 1.27, "H_lambda": 1.0, "H_0": 1.226},
    ...      "b_B/b_G": {"hdi_low": 0.89, "hdi_high": 0.97, "H_lambda": 1.0, "H_0": 0.844}}
    >>> ratio_disagreement("inconsistent", r) is None
    True
    >>> ratio_disagreement("wavelength-independent", r)  # doctest: +ELLIPSIS
    "H_free's b_B/b_G 94 % HDI [0.89, 0.97] excludes H_0's prediction 0.844..."
    """

    def inside(key: str, h: str) -> bool:
        r = ratios[key]
        tol = RATIO_TOLERANCE * abs(r[h])
        return r["hdi_low"] - tol <= r[h] <= r["hdi_high"] + tol

    def excluded(key: str, h: str) -> str:
        r = ratios[key]
        return (
            f"H_free's {key} 94 % HDI [{r['hdi_low']:.3g}, {r['hdi_high']:.3g}] excludes "
            f"{h}'s prediction {r[h]:.3g}"
        )

    named = {"consistent": "H_lambda", "wavelength-independent": "H_0"}.get(verdict)
    if named is not None:
        out = [excluded(k, named) for k in ratios if not inside(k, named)]
        if out:
            return "; ".join(out) + f", though the ELPD names {named}"
        return None
    if verdict == "inconsistent":
        kept = [h for h in ("H_lambda", "H_0") if all(inside(k, h) for k in ratios)]
        if kept:
            return (
                f"H_free's b ratio HDIs contain {' and '.join(kept)}'s predictions, though the "
                "ELPD puts H_free ahead"
            )
    return None


def _short_of(
    delta: Mapping[str, Mapping[str, float]], n_params: Mapping[str, int], h: str, factor: float
) -> tuple[float, float, int] | None:
    """``(d, dse, extra)`` when H_free's ELPD falls short of nested ``h`` beyond its price."""
    d, dse = _diff(delta, "H_free", h)
    extra = max(n_params["H_free"] - n_params[h], 0)
    return (d, dse, extra) if d < -(extra + factor * dse) else None


def nested_below(
    delta: Mapping[str, Mapping[str, float]],
    n_params: Mapping[str, int],
    *,
    factor: float = DSE_FACTOR,
) -> list[str]:
    """The hypotheses H_free nests and scores clearly below (:func:`nesting_warnings`)."""
    return [h for h in ("H_lambda", "H_0") if _short_of(delta, n_params, h, factor)]


def nesting_warnings(
    delta: Mapping[str, Mapping[str, float]],
    n_params: Mapping[str, int],
    *,
    factor: float = DSE_FACTOR,
) -> list[str]:
    """Warnings when H_free, which nests H_λ and H_0, scores clearly below either.

    H_free with equal per-channel PSDs is H_λ, and with ``b_c = b λ_c / λ_G`` it is H_0, so at
    its mode its ELPD can fall short of theirs only by about the price of its extra parameters
    (one unit of ELPD each). A deficit beyond that by more than ``factor`` paired standard
    errors means that H_free's chains have not found its mode or that the LOO estimates are
    off (high Pareto k); either way the comparison, whatever its verdict, is not trustworthy.

    Parameters
    ----------
    delta : mapping
        ``"A-B"`` -> ``{delta, dse}`` for every pair (either orientation).
    n_params : mapping
        Hypothesis -> number of sampled parameters.
    factor : float
        Margin in paired standard errors.

    Returns
    -------
    list of str
        One warning per nested hypothesis that H_free falls short of; empty when none.
    """
    out = []
    for h in ("H_lambda", "H_0"):
        short = _short_of(delta, n_params, h, factor)
        if short is not None:
            d, dse, extra = short
            out.append(
                f"H_free nests {h} but its ELPD is lower by {-d:.0f}, more than its {extra} extra "
                f"parameters + {factor:g} dse ({dse:.0f}) explain: its chains missed its mode or "
                f"LOO is off, so the comparison is not reliable; fit longer (raise max_steps) and "
                f"check the Pareto k"
            )
    return out


# ---- cells, f ranges and the knee ---------------------------------------------------------------


def _x_grid(det: DetTest) -> np.ndarray:
    return f_coordinate(det.theta_h[:, None], det.theta_d[None, :])


def _hdi(draws: np.ndarray) -> tuple[float, float]:
    import arviz_stats

    lo, hi = np.asarray(arviz_stats.hdi(np.asarray(draws, dtype=float).ravel(), prob=CI_PROB))
    return float(lo), float(hi)


def _stat(draws: np.ndarray) -> dict[str, float]:
    lo, hi = _hdi(draws)
    return {"mean": float(np.mean(draws)), "hdi_low": lo, "hdi_high": hi}


def _draws(fit: FitOutput, name: str) -> np.ndarray:
    return np.asarray(fit.run["posterior"][name].values, dtype=float).ravel()


def knee_check(fits: Mapping[str, FitOutput], det: DetTest) -> dict:
    """Whether the observed f range contains the PSD's knee, for H_λ and H_0 (module docs).

    Parameters
    ----------
    fits : mapping
        At least ``"H_lambda"`` and ``"H_0"``.
    det : DetTest
        The derivative test of the data (its diffraction-dominated cells give the f range).

    Returns
    -------
    dict
        ``in_range`` (bool), ``f_range`` -> hypothesis -> channel -> ``[f_min, f_max]``
        (1/µm, None for a channel without such cells), ``knee_f`` -> hypothesis ->
        ``{mean, hdi_low, hdi_high}`` of 1/psd_b, and ``cells`` per channel.
    """
    cells = diffraction_cells(det)
    x = _x_grid(det)
    f_range: dict[str, dict] = {}
    knee: dict[str, dict] = {}
    ok = True
    for h in ("H_lambda", "H_0"):
        fit = fits[h]
        spec = fit.spec
        b = _draws(fit, "psd_b")
        knee[h] = _stat(1.0 / b)
        lam = _mean_wavelengths(fit)
        if spec.diffraction == "diffraction-achromatic":
            lam = np.full(3, lam[1])
        f_range[h] = {}
        for c, ch in enumerate(_RGB):
            xs = x[cells[..., c]]
            if xs.size == 0:
                f_range[h][ch] = None
                ok = False
                continue
            lo, hi = float(xs.min() / lam[c]), float(xs.max() / lam[c])
            f_range[h][ch] = [lo, hi]
            ok = ok and lo <= knee[h]["hdi_low"] and knee[h]["hdi_high"] <= hi
    return {
        "in_range": bool(ok),
        "f_range": f_range,
        "knee_f": knee,
        "cells": {ch: int(cells[..., c].sum()) for c, ch in enumerate(_RGB)},
    }


def _mean_wavelengths(fit: FitOutput) -> np.ndarray:
    """Channel wavelengths of a fit (µm); the posterior mean ratios with free wavelengths."""
    spec = fit.spec
    params = {}
    if spec.free_wavelengths:
        for n in ("lambda_R_over_G", "lambda_B_over_G"):
            params[n] = float(np.mean(_draws(fit, n)))
    return channel_wavelengths(spec, params)


# ---- residuals by region (bayesbrdf.residuals) ------------------------------------------------


def misfit_summary(residuals: Mapping[str, ResidualMap]) -> dict:
    """Smooth misfit of each hypothesis and the contrast between them, on the diffraction cells.

    What ``misfit-exceeds-contrast`` (:func:`decide`) reads: per hypothesis,
    :func:`smooth_misfit` of its residual over the diffraction-shaped cells; per pair ``A-B``
    of :data:`PAIRS`, the rms over the same cells of the difference of their posterior-mean
    predictions (``r_B − r_A = m_A − m_B``), how far apart the two hypotheses' lobes are where
    the question lives.

    Parameters
    ----------
    residuals : mapping
        Hypothesis -> :class:`ResidualMap` (:func:`residual_map`), with the same regions.

    Returns
    -------
    dict
        ``{"smooth": {H: ...}, "rms": {H: ...}, "noise": {H: ...}, "contrast": {"A-B": ...},
        "n": cells × channels}``, in log ρ; None where no cell is selected.
    """
    mask = residuals[HYPOTHESES[0]].regions["diffraction"]
    parts = {h: smooth_misfit(residuals[h].r, mask) for h in HYPOTHESES}
    out: dict = {k: {h: parts[h][k] for h in HYPOTHESES} for k in ("smooth", "rms", "noise")}
    out["n"] = parts[HYPOTHESES[0]]["n"]
    out["contrast"] = {}
    for a, b in PAIRS:
        d = (residuals[b].r - residuals[a].r)[np.asarray(mask, dtype=bool)]
        d = d[np.isfinite(d)]
        out["contrast"][f"{a}-{b}"] = float(np.sqrt(np.mean(d * d))) if d.size else None
    return out


#: The hypothesis each definite verdict names, and those it rejects.
NAMED_BY = {
    "consistent": ("H_lambda", ("H_0",)),
    "wavelength-independent": ("H_0", ("H_lambda",)),
    "inconsistent": ("H_free", ("H_lambda", "H_0")),
}


def misfit_ratio(verdict: str, misfit: Mapping) -> tuple[float, str] | None:
    """How far the hypothesis ``verdict`` names misfits, against what separates it.

    The smooth misfit of the named hypothesis (:data:`NAMED_BY`) on the diffraction-shaped
    cells over the contrast to the closest hypothesis the verdict rejects
    (:func:`misfit_summary`).

    Parameters
    ----------
    verdict : str
        The ELPD's verdict.
    misfit : mapping
        :func:`misfit_summary`.

    Returns
    -------
    tuple or None
        ``(ratio, closest)``; None for ``inconclusive`` or without diffraction-shaped cells.
        A zero contrast gives an infinite ratio.
    """
    if verdict not in NAMED_BY:
        return None
    named, rejected = NAMED_BY[verdict]
    m = misfit["smooth"][named]
    contrast = misfit["contrast"]
    cs = [contrast.get(f"{named}-{g}", contrast.get(f"{g}-{named}")) for g in rejected]
    if m is None or any(c is None for c in cs):
        return None
    c, closest = min(zip(cs, rejected, strict=True))
    return (m / c if c > 0 else math.inf), closest


def _capped_ratio(got: tuple[float, str] | None) -> float | None:
    """A :func:`misfit_ratio` for the summary: a zero contrast's infinity capped at 1e6 (JSON)."""
    return None if got is None else min(got[0], 1e6)


def misfit_excess(
    verdict: str, misfit: Mapping, max_ratio: float = MAX_MISFIT_TO_CONTRAST
) -> str | None:
    """Why the named hypothesis's misfit outweighs what separates it, or None.

    For a definite ``verdict``, the hypothesis it names (:data:`NAMED_BY`) must fit the
    diffraction-shaped cells more closely than its lobe differs there from the closest
    hypothesis the verdict rejects: ``smooth ≤ max_ratio · contrast``
    (:func:`misfit_ratio`). Otherwise the ELPD ranks two lobes by how they absorb a
    misfit, not by the wavelength law.

    Parameters
    ----------
    verdict : str
        The ELPD's verdict.
    misfit : mapping
        :func:`misfit_summary`.
    max_ratio : float
        Largest misfit-to-contrast ratio that lets the verdict stand.

    Returns
    -------
    str or None
        The reason's message, or None when the check passes or does not apply.

    Examples
    --------
    >>> from bayesbrdf.wavelength import misfit_excess
    >>> misfit = {"smooth": {"H_lambda": 0.2, "H_0": 0.25, "H_free": 0.18},
    ...           "contrast": {"H_lambda-H_0": 0.05, "H_free-H_lambda": 0.03,
    ...                        "H_free-H_0": 0.06}}
    >>> misfit_excess("consistent", misfit)[:44]
    'H_lambda misfits the diffraction-shaped cell'
    >>> misfit_excess("inconclusive", misfit) is None
    True
    """
    got = misfit_ratio(verdict, misfit)
    if got is None or got[0] <= max_ratio:
        return None
    named = NAMED_BY[verdict][0]
    ratio, closest = got
    return (
        f"{named} misfits the diffraction-shaped cells by {misfit['smooth'][named]:.3f} in log ρ "
        f"(smooth rms), {ratio:.2f} × the distance of its lobe there from {closest}'s (at most "
        f"{max_ratio:g}): the ELPD ranks how the lobes absorb a misfit, not the wavelength law"
    )


def _obs_in(fit: FitOutput, mask: np.ndarray) -> np.ndarray:
    """(n_obs,) bool: the run's observations whose (cell, channel) ``mask`` (90, 90, 3) holds."""
    const = fit.run["constant_data"]
    ih = np.asarray(const["cell_i_theta_h"].values, dtype=int)
    id_ = np.asarray(const["cell_i_theta_d"].values, dtype=int)
    ch = np.asarray(fit.run["observed_data"]["obs_channel"].values, dtype=int)
    return np.asarray(mask, dtype=bool)[ih, id_, ch]


# ---- ratios -------------------------------------------------------------------------------------


def predicted_ratios(spec_lambda: ModelSpec, r_sampled: Sequence[float] | None = None) -> dict:
    """What H_λ and H_0 predict for ``b_R/b_G`` and ``b_B/b_G`` (module docstring).

    Parameters
    ----------
    spec_lambda : ModelSpec
        H_λ's model (its fixed wavelengths, or band centroids in bands mode).
    r_sampled : sequence of float, optional
        With free wavelengths, H_λ's posterior mean (λ_R/λ_G, λ_B/λ_G).

    Returns
    -------
    dict
        ``{"b_R/b_G": {"H_lambda": ..., "H_0": ...}, "b_B/b_G": {...}}``.
    """
    lam = channel_wavelengths(replace(spec_lambda, free_wavelengths=False), {})
    fixed = (lam[0] / lam[1], lam[2] / lam[1])
    r = fixed if r_sampled is None else tuple(float(v) for v in r_sampled)
    return {
        key: {"H_lambda": float(fixed[i] / r[i]), "H_0": float(fixed[i])}
        for i, key in enumerate(("b_R/b_G", "b_B/b_G"))
    }


def ratio_summary(fits: Mapping[str, FitOutput]) -> tuple[dict, dict | None]:
    """Posterior of H_free's b ratios beside the predictions, and H_λ's sampled λ ratios.

    Returns
    -------
    tuple
        ``ratios`` (``b_R/b_G``, ``b_B/b_G`` -> ``mean``, ``hdi_low``, ``hdi_high``,
        ``H_lambda``, ``H_0``) and ``wavelength_ratios`` (None unless H_λ sampled them:
        ``lambda_R/lambda_G``, ``lambda_B/lambda_G`` -> ``mean``, ``hdi_low``, ``hdi_high``,
        ``assumed`` (the fixed value), ``H_0`` (1)).
    """
    free = fits["H_free"]
    b_g = _draws(free, "psd_b_G")
    lam_fit = fits["H_lambda"]
    r_mean = None
    wl = None
    if lam_fit.spec.free_wavelengths:
        lam = channel_wavelengths(replace(lam_fit.spec, free_wavelengths=False), {})
        wl = {}
        r_mean = []
        for key, name, i in (
            ("lambda_R/lambda_G", "lambda_R_over_G", 0),
            ("lambda_B/lambda_G", "lambda_B_over_G", 2),
        ):
            draws = _draws(lam_fit, name)
            wl[key] = _stat(draws) | {"assumed": float(lam[i] / lam[1]), "H_0": 1.0}
            r_mean.append(float(np.mean(draws)))
    pred = predicted_ratios(lam_fit.spec, r_mean)
    ratios = {}
    for key, ch in (("b_R/b_G", "R"), ("b_B/b_G", "B")):
        ratios[key] = _stat(_draws(free, f"psd_b_{ch}") / b_g) | pred[key]
    return ratios, wl


# ---- the figure's data --------------------------------------------------------------------------


@dataclass
class FigureData:
    """What :func:`bayesbrdf.plots.plot_wavelength` draws for one source.

    Attributes
    ----------
    name : str
        Source name (row title).
    verdict : str
        The verdict, for the title.
    x : list of numpy.ndarray
        Per channel, ``x = 2 sin θh cos θd`` of the diffraction-dominated cells.
    f : list of numpy.ndarray
        Per channel, ``f_c = x/λ_c`` (1/µm) of the same cells.
    rho : list of numpy.ndarray
        Per channel, the φd-mean BRDF ρ̄ (1/sr) of those cells.
    wavelengths : numpy.ndarray
        (3,) λ_c used for f (µm).
    f_grid : numpy.ndarray
        (n,) frequencies of the lobe curves.
    lobe_mean, lobe_low, lobe_high : numpy.ndarray
        (3, n) posterior mean and 94 % pointwise HDI of H_λ's diffraction lobe per channel.
    floor : numpy.ndarray
        (3,) posterior mean Lambert floor kd_c/π (NaN without a Lambert lobe).
    n_cells : int
        The §4 count.
    """

    name: str
    verdict: str
    x: list
    f: list
    rho: list
    wavelengths: np.ndarray
    f_grid: np.ndarray
    lobe_mean: np.ndarray
    lobe_low: np.ndarray
    lobe_high: np.ndarray
    floor: np.ndarray
    n_cells: int


def lobe_curves(fit: FitOutput, f: np.ndarray, n_draws: int = _CURVE_DRAWS) -> np.ndarray:
    """H_λ's (or H_0's) diffraction lobe per channel as a function of f_c = x/λ_c.

    Parameters
    ----------
    fit : FitOutput
        A fit with effect ``diffraction`` or ``diffraction-achromatic``.
    f : numpy.ndarray
        (n,) frequencies (1/µm) in each channel's own coordinate x/λ_c, λ_c the channel's
        wavelength (posterior mean with free wavelengths).
    n_draws : int
        Posterior draws used, evenly spaced over the pooled draws.

    Returns
    -------
    numpy.ndarray
        (S, 3, n) lobe values in 1/sr. In bands mode channel c is the band-weighted lobe at
        x = f λ_c (centroid λ_c), so the channels need not coincide there.
    """
    spec = fit.spec
    names = [n for n in spec.parameter_names if n.startswith(("psd_", "lambda_"))]
    draws = {n: _draws(fit, n) for n in names}
    total = next(iter(draws.values())).size
    idx = np.unique(np.linspace(0, total - 1, min(n_draws, total)).round().astype(int))
    lam_c = _mean_wavelengths(fit)
    x = np.asarray(f, dtype=float)[None, :] * lam_c[:, None]  # (3, n)
    kind, _ = parse_spectral(spec.spectral)
    out = np.empty((idx.size, 3, x.shape[1]))
    for s, i in enumerate(idx):
        p = {n: float(v[i]) for n, v in draws.items()}
        psd = _psd_channels(spec, p)
        amp, c = psd["psd_A"][:, None], psd["psd_c"][:, None]
        b_seen = float(p["psd_b"])
        if spec.diffraction == "diffraction-achromatic":
            lam_seen = np.full((3, 1), lam_c[1])
            out[s] = psd_2015(x / lam_seen, amp, b_seen, c)
        elif kind != "effective":
            wl, w = spectral_nodes(spec.spectral)
            vals = psd_2015(
                x[:, None, :] / wl[None, :, None], amp[:, :, None], b_seen, c[:, :, None]
            )
            out[s] = np.einsum("cj,cjn->cn", w, vals)
        else:
            lam_seen = channel_wavelengths(spec, p)[:, None]
            out[s] = psd_2015(x / lam_seen, amp, b_seen, c)
    return out


def figure_data(fits: Mapping[str, FitOutput], verdict: str, name: str) -> FigureData:
    """The data of the 2015 paper's figure 2(a) for one source (H_λ's lobe, §4's cells)."""
    import arviz_stats

    fit = fits["H_lambda"]
    det = fit.dettest
    cells = diffraction_cells(det)
    x = _x_grid(det)
    lam = _mean_wavelengths(fit)
    xs = [x[cells[..., c]] for c in range(3)]
    rho = [fit.reduced.mean[..., c][cells[..., c]] for c in range(3)]
    fs = [xs[c] / lam[c] for c in range(3)]
    pos = np.concatenate([v[v > 0] for v in fs])
    lo, hi = (pos.min(), pos.max()) if pos.size else (0.1, 5.0)
    f_grid = np.geomspace(max(lo / 4.0, 1e-4), hi * 1.5, 160)
    curves = lobe_curves(fit, f_grid)
    band = np.asarray(arviz_stats.hdi(np.moveaxis(curves, 0, -1), prob=CI_PROB))
    floor = np.full(3, np.nan)
    if fit.spec.has_lambert:
        floor = np.array([np.mean(_draws(fit, f"kd_{c}")) for c in _RGB]) / np.pi
    return FigureData(
        name=name,
        verdict=verdict,
        x=xs,
        f=fs,
        rho=rho,
        wavelengths=lam,
        f_grid=f_grid,
        lobe_mean=curves.mean(axis=0),
        lobe_low=band[..., 0],
        lobe_high=band[..., 1],
        floor=floor,
        n_cells=n_diffraction_cells(det),
    )


# ---- the test -----------------------------------------------------------------------------------


def _prefixed(progress: Callable[[str], None] | None, h: str) -> Callable[[str], None] | None:
    """``progress`` with the hypothesis before each line."""
    if progress is None:
        return None
    return lambda message: progress(f"{h}: {message}")


def _loo_json(res) -> dict:
    from bayesbrdf.inference.results import HIGH_K

    k = np.asarray(res.pareto_k, dtype=float)
    k_max = float(np.max(k))
    return {
        "elpd": float(res.elpd),
        "se": float(res.se),
        "p_loo": float(res.p_loo),
        "pareto_k_max": k_max,
        "n_high_k": int(np.sum(k > HIGH_K)),
        "k_threshold": float(res.good_k),
        "reliable": bool(k_max <= res.good_k),
        "n_obs": int(k.size),
    }


@dataclass
class WavelengthResult:
    """Everything :func:`wavelength_test` computed.

    Attributes
    ----------
    summary : dict
        The JSON document of ``bayesbrdf wavelength`` (DESIGN §8 keys and more).
    fits : dict
        Hypothesis -> :class:`bayesbrdf.fitting.FitOutput`.
    figure : FigureData
        The data of figure 2(a).
    residuals : dict
        Hypothesis -> :class:`ResidualMap`.
    residual : ResidualMap or None
        The best hypothesis's (by the ELPD the verdict used), for the residual-map figure.
    """

    summary: dict
    fits: dict = field(repr=False)
    figure: FigureData = field(repr=False)
    residuals: dict = field(default_factory=dict, repr=False)
    residual: ResidualMap | None = field(default=None, repr=False)


def _n_blocks_with_data(table: BRDFTable) -> int:
    """Blocks (:data:`bayesbrdf.cv.BLOCK_SHAPE`) holding a cell with data, before any fit."""
    from bayesbrdf.cv import n_blocks
    from bayesbrdf.reduction import reduce_table

    reduced = reduce_table(table)
    cells = (np.asarray(reduced.valid) & np.asarray(reduced.bins).any(axis=2)).any(axis=2)
    return n_blocks(cells)


def hypothesis_options(options: FitOptions, h: str, *, seeded: bool) -> FitOptions:
    """The settings of hypothesis ``h``'s fit: ``options``, but for a seeded H_free's MAP starts.

    H_free's MAP search, seeded with the optima of the hypotheses it nests, runs
    ``n_map_starts`` local optimisations (with its block restarts) instead of
    ``n_map_starts_free``, whichever is fewer (module docstring, "Starts").

    Examples
    --------
    >>> from bayesbrdf.fitting import FitOptions
    >>> from bayesbrdf.wavelength import hypothesis_options
    >>> hypothesis_options(FitOptions(), "H_free", seeded=True).n_map_starts_free
    4
    >>> hypothesis_options(FitOptions(), "H_free", seeded=False).n_map_starts_free
    16
    """
    if h != "H_free" or not seeded:
        return options
    return replace(options, n_map_starts_free=min(options.n_map_starts, options.n_map_starts_free))


def cv_method(cv: str, *, psis_reliable: bool, gated_by: Sequence[str] = ()) -> str:
    """The cross-validation ``cv`` resolves to: ``"psis"`` or ``"kfold"``.

    ``auto`` is K-fold only where it can change the verdict: PSIS is unreliable for some
    hypothesis and no gate that K-fold cannot lift (``gated_by``: too few cells, the knee not
    observed, an unconverged fit) already makes the verdict inconclusive.

    Parameters
    ----------
    cv : str
        One of :data:`CV_METHODS`.
    psis_reliable : bool
        Whether every Pareto k of all three hypotheses is at or below its threshold.
    gated_by : sequence of str
        Reason codes of the gates that do not depend on the cross-validation.

    Returns
    -------
    str

    Examples
    --------
    >>> from bayesbrdf.wavelength import cv_method
    >>> cv_method("auto", psis_reliable=False)
    'kfold'
    >>> cv_method("auto", psis_reliable=False, gated_by=["not-converged:H_0"])
    'psis'
    >>> cv_method("kfold", psis_reliable=True, gated_by=["not-converged:H_0"])
    'kfold'
    """
    if cv == "auto":
        return "psis" if psis_reliable or gated_by else "kfold"
    return cv


def wavelength_test(
    table: BRDFTable,
    base: ModelSpec,
    options: FitOptions | None = None,
    *,
    name: str | None = None,
    progress: Callable[[str], None] | None = None,
    cv: str = "auto",
    k: int = DEFAULT_K,
    fold_steps: float = FOLD_STEPS,
) -> WavelengthResult:
    """Fit H_λ, H_0 and H_free to one table, compare them by cross-validation, give the verdict.

    Cross-validation (``cv``): ``psis`` is PSIS-LOO on each full fit; ``kfold`` is blocked
    K-fold (:func:`bayesbrdf.cv.kfold`: K refits per hypothesis, each warm-started from its
    full fit, the same folds for all three); ``auto`` is PSIS when every Pareto k of all three
    is reliable and K-fold otherwise, except that it skips K-fold (a warning and
    ``cv["kfold_skipped_for"]`` say why) when a gate that K-fold cannot lift already makes the
    verdict inconclusive: too few diffraction cells, the knee outside the observed f range, or
    an unconverged fit. Either way the paired differences' SEs come from the
    sums over blocks of cells (:func:`compare_hypotheses` with ``groups``), and the ELPDs are
    also compared over the diffraction-shaped cells alone (``delta_diffraction``, reported,
    not used by the verdict). The best hypothesis's standardized residuals by region
    (:func:`residual_map`) gate the verdict (``model-inadequate``).

    Parameters
    ----------
    table : BRDFTable
        The data.
    base : ModelSpec
        Base model and options (:func:`hypothesis_specs`; its specular lobe with
        :func:`with_specular`).
    options : FitOptions, optional
        Sampling settings, the same for the three fits (default ``FitOptions()``).
    name : str, optional
        Source name for the summary (default ``table.name``).
    progress : callable, optional
        Told the stages of each fit, prefixed with its hypothesis
        (:func:`bayesbrdf.fitting.fit_table`).
    cv : str
        One of :data:`CV_METHODS`.
    k : int
        Number of folds for K-fold.
    fold_steps : float
        Share of a full fit's steps each fold samples (:func:`bayesbrdf.cv.fold_options`).

    Returns
    -------
    WavelengthResult

    Raises
    ------
    BadInput
        From :func:`check_wavelength_options` (the mixture likelihood, a bad ``cv`` or K,
        more folds than blocks with data), :func:`hypothesis_specs` or the fits (empty
        channel, no valid derivative-test cell, ...); all before any fit.
    WorkFailed
        When the three fits do not share their observations.
    """
    from bayesbrdf.cv import BLOCK_SHAPE, kfold, obs_blocks
    from bayesbrdf.inference.results import compute_loo, run_info

    t0 = time.perf_counter()
    options = FitOptions() if options is None else options
    check_wavelength_options(options, cv=cv, k=k, fold_steps=fold_steps)
    name = name or table.provenance.get("source") or table.name
    specs = hypothesis_specs(base)
    if cv != "psis":
        check_k(k, _n_blocks_with_data(table))
    fits: dict[str, FitOutput] = {}
    maps: dict[str, dict] = {}
    wall: dict[str, float] = {}
    map_s: dict[str, float] = {}
    loo = {}
    for h in HYPOTHESES:
        starts = [map_parameters(maps[g], specs[g], specs[h]) for g in maps]
        t = time.perf_counter()
        fits[h] = fit_table(
            table,
            specs[h],
            hypothesis_options(options, h, seeded=bool(starts)),
            starts=starts,
            progress=_prefixed(progress, h),
        )
        loo[h] = compute_loo(fits[h].run)
        wall[h] = time.perf_counter() - t
        map_s[h] = fits[h].map_s
        maps[h] = run_info(fits[h].run)["map"]
    sizes = {h: loo[h].elpd_i.size for h in HYPOTHESES}
    if len(set(sizes.values())) != 1:
        raise WorkFailed(f"the three fits have different observations ({sizes}); cannot pair")
    loo_json = {h: _loo_json(loo[h]) for h in HYPOTHESES}
    psis_ok = all(loo_json[h]["reliable"] for h in HYPOTHESES)
    det = fits["H_lambda"].dettest
    n_cells = n_diffraction_cells(det)
    knee = None
    if base.channel_amplitudes == "free":
        knee = knee_check(fits, det)
    converged = {h: bool(run_info(fits[h].run)["sampling"]["converged"]) for h in HYPOTHESES}
    # What gates the verdict whatever the cross-validation says (auto skips K-fold then).
    fixed_gates = [
        *(["too-few-cells"] if n_cells < AUTO_MIN_CELLS else []),
        *(["knee-not-observed"] if knee is not None and not knee["in_range"] else []),
        *(f"not-converged:{h}" for h in HYPOTHESES if not converged[h]),
    ]
    method = cv_method(cv, psis_reliable=psis_ok, gated_by=fixed_gates)
    kfold_skipped = cv == "auto" and method == "psis" and not psis_ok
    groups = obs_blocks(fits["H_lambda"].obs_cells())
    kf = {}
    kfold_wall: dict[str, float] = {}
    if method == "kfold":
        for h in HYPOTHESES:
            kf[h] = kfold(
                table, fits[h], options, k=k, fold_steps=fold_steps,
                progress=_prefixed(progress, f"{h} K-fold"),
            )  # fmt: skip
            kfold_wall[h] = kf[h].wall_s
        elpd_i = {h: kf[h].elpd_i for h in HYPOTHESES}
        cv_reliable = {h: kf[h].reliable for h in HYPOTHESES}
    else:
        elpd_i = {h: loo[h].elpd_i for h in HYPOTHESES}
        cv_reliable = {h: loo_json[h]["reliable"] for h in HYPOTHESES}
    cmp = compare_hypotheses(elpd_i, groups)
    in_diff = _obs_in(fits["H_lambda"], diffraction_cells(det))
    cmp_diff = compare_hypotheses(elpd_i, groups, in_diff) if in_diff.any() else None
    elpd_values = {h: v["elpd"] for h, v in cmp["elpd"].items()}
    best = max(HYPOTHESES, key=lambda h: elpd_values[h])
    residuals = {h: residual_map(fits[h], h, name, seed=options.seed) for h in HYPOTHESES}
    rms_diff = residuals[best].summary["diffraction"]["all"]["rms"]
    misfit = misfit_summary(residuals)
    n_params = {h: len(fits[h].spec.parameter_names) for h in HYPOTHESES}
    ratios, wl_ratios = ratio_summary(fits)
    verdict, reasons = decide(
        elpd_values,
        cmp["delta"],
        n_cells=n_cells,
        knee_in_range=None if knee is None else knee["in_range"],
        converged=converged,
        loo_reliable=cv_reliable,
        nested_below=nested_below(cmp["delta"], n_params),
        cv=method,
        rms_diffraction=rms_diff,
        ratios=ratios,
        misfit=misfit,
    )
    unreliable = [h for h in HYPOTHESES if not loo_json[h]["reliable"]]
    warnings = []
    if unreliable:
        warnings.append(
            "LOO unreliable (Pareto k above threshold) for "
            + ", ".join(
                f"{h} (max k {loo_json[h]['pareto_k_max']:.2f} > {loo_json[h]['k_threshold']:.2f}, "
                f"{loo_json[h]['n_high_k']} obs with k > 0.7)"
                for h in unreliable
            )
            + ("; compared by K-fold instead" if method == "kfold" else "")
        )
    if kfold_skipped:
        warnings.append(
            "K-fold skipped: the verdict is gated whatever the cross-validation says ("
            + ", ".join(fixed_gates)
            + "); ask for it with cv='kfold'"
        )
    if method == "kfold" and not all(cv_reliable.values()):
        warnings.append(
            "K-fold refits did not mix for "
            + ", ".join(
                f"{h} (worst fold nested R-hat {max(kf[h].fold_max_nested_rhat):.3f})"
                for h in HYPOTHESES
                if not cv_reliable[h]
            )
        )
    if not all(converged.values()):
        warnings.append("not converged: " + ", ".join(h for h in HYPOTHESES if not converged[h]))
    warnings.extend(nesting_warnings(cmp["delta"], n_params))
    summary = {
        "format_version": SUMMARY_FORMAT,
        "source": name,
        "verdict": verdict,
        "elpd_verdict": reasons[-1]["verdict"],
        "reasons": reasons,
        "warnings": warnings,
        "cv": {
            "requested": cv,
            "method": method,
            "kfold_skipped_for": fixed_gates if kfold_skipped else [],
            "k": int(k) if method == "kfold" else None,
            "block_shape": list(BLOCK_SHAPE),
            "n_blocks": int(np.unique(groups).size),
        },
        "elpd": cmp["elpd"],
        "delta": cmp["delta"],
        "elpd_diffraction": None if cmp_diff is None else cmp_diff["elpd"],
        "delta_diffraction": None if cmp_diff is None else cmp_diff["delta"],
        "n_obs_diffraction": int(in_diff.sum()),
        "ratios": ratios,
        "wavelength_ratios": wl_ratios,
        "n_diffraction_cells": int(n_cells),
        "min_diffraction_cells": AUTO_MIN_CELLS,
        "diffraction_cell_rule": {"min_prior": AUTO_MIN_PRIOR, "min_delta": AUTO_MIN_DELTA},
        "knee": knee,
        "loo_reliable": {h: loo_json[h]["reliable"] for h in HYPOTHESES},
        "cv_reliable": cv_reliable,
        "loo": loo_json,
        "kfold": {h: kf[h].to_json() for h in HYPOTHESES} if kf else None,
        "residuals": {h: residuals[h].summary for h in HYPOTHESES},
        "residual_best": best,
        "rms_z_diffraction": rms_diff,
        "max_rms_z_diffraction": MAX_RMS_Z_DIFFRACTION,
        "residual_standardization": (
            f"(y - m) / sqrt(E[sigma0^2] + s_noise^2), m the posterior-mean model log rho over "
            f"{RESIDUAL_DRAWS} draws"
        ),
        "misfit": misfit,
        "misfit_to_contrast": _capped_ratio(misfit_ratio(reasons[-1]["verdict"], misfit)),
        "max_misfit_to_contrast": MAX_MISFIT_TO_CONTRAST,
        "sigma0": {
            h: _stat(_draws(fits[h], "sigma0"))
            if "sigma0" in fits[h].run["posterior"].data_vars
            else None
            for h in HYPOTHESES
        },
        "converged": converged,
        "hypotheses": {h: specs[h].name for h in HYPOTHESES},
        "specular": specs["H_lambda"].specular,
        "model": base.to_dict(),
        "wavelengths": [float(v) for v in channel_wavelengths(specs["H_0"], {})],
        "seed": options.seed,
        "max_steps": options.max_steps,
        "fit_wall_s": wall,
        "kfold_wall_s": kfold_wall or None,
        "map_s": map_s,
        "wall_s": time.perf_counter() - t0,
    }
    figure = figure_data(fits, verdict, name)
    summary["wall_s"] = time.perf_counter() - t0
    return WavelengthResult(
        summary=summary, fits=fits, figure=figure, residuals=residuals, residual=residuals[best]
    )
