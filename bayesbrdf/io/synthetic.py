"""Synthetic materials with known parameters (DESIGN §1.3, the ``synthetic:PRESET`` source).

A synthetic table is the reference model (:func:`bayesbrdf.physics.lobes.evaluate`) at the
MERL bin angles, times mean-one multiplicative log-normal noise ``exp(S z − S²/2)``
(z ~ Normal(0, 1), independent per bin and channel), masked exactly where a direction is
below the horizon at the bin angle. Everything needed to reproduce it is its *truth*: a dict
(and ``F.truth.json`` file) with the model options of :meth:`ModelSpec.to_dict`, the bin
``convention``, ``noise``, ``seed`` and ``parameters`` by the names of DESIGN §2.6.

Every preset's parameters lie strictly inside the default priors of DESIGN §6.

A truth may also give ``ndf_mixture``, a list of ``[weight, alpha]`` GGX lobes (weights
summing to 1): the specular lobe then has that normalised mixture as its D, and its Smith
masking is computed from that D by the tabulated machinery of
:mod:`bayesbrdf.physics.tabulated` (the model must be ``tabulated``; its ``ndf_c*``
parameters are then the least-squares closest spline, :meth:`SplineNdf.fit`, recorded for
reference but not used to synthesise): a truth outside the spline family.

The preset ``two-lobe-diffraction`` has an NDF that is neither GGX nor Beckmann, inside the
family: the ``tabulated`` spline (K = 10) closest to the mixture 0.6 GGX(0.05) + 0.4 GGX(0.3)
(so that its true D is defined exactly, and ``evaluate`` is its noiseless model).
"""

import json
import math
import os
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType

import numpy as np

from bayesbrdf.core.errors import BadInput
from bayesbrdf.core.table import BRDFTable
from bayesbrdf.physics.geometry import CONVENTIONS, bin_angles, both_above_horizon
from bayesbrdf.physics.lobes import evaluate
from bayesbrdf.physics.model import DEFAULT_WAVELENGTHS, ModelSpec

__all__ = [
    "MODEL_OPTION_KEYS",
    "PRESETS",
    "Preset",
    "TRUTH_KEYS",
    "TWO_LOBES",
    "check_parameter_values",
    "mixture_coefficients",
    "mixture_d",
    "preset_truth",
    "read_params_file",
    "spec_from_truth",
    "synthetic_table",
    "table_from_truth",
]

#: Keys of a truth / params file that describe the model (those of ``ModelSpec.to_dict``).
MODEL_OPTION_KEYS = (
    "model",
    "fresnel",
    "masking",
    "channel_amplitudes",
    "spectral",
    "wavelengths",
    "metal",
    "free_ks",
    "free_wavelengths",
    "ndf_knots",
    "ndf_prior_scale",
)
#: Every key a truth / params file may hold.
TRUTH_KEYS = (
    "preset",
    *MODEL_OPTION_KEYS,
    "convention",
    "noise",
    "seed",
    "parameters",
    "ndf_mixture",
)


@dataclass(frozen=True)
class Preset:
    """A synthetic material: a model, its true parameters, a noise level and a seed.

    Attributes
    ----------
    name : str
        The preset's name (``synthetic:NAME``).
    description : str
        One line: what the material is for.
    model : str
        ``+``-joined effects.
    parameters : mapping of str to float
        True values, by the names of ``ModelSpec.parameter_names``.
    noise : float
        Log-normal σ of the multiplicative noise.
    seed : int
        Seed of the noise.
    fresnel, masking, channel_amplitudes, spectral : str
        Model options (see :class:`bayesbrdf.physics.model.ModelSpec`).
    wavelengths : tuple of float
        Effective wavelengths (µm).
    ndf_mixture : tuple of (weight, alpha) or None
        A GGX mixture as the true D (module docstring); ``tabulated`` models only; the
        ``ndf_c*`` parameters should then be its closest spline (:func:`mixture_coefficients`).
    """

    name: str
    description: str
    model: str
    parameters: Mapping[str, float]
    noise: float
    seed: int
    fresnel: str = "schlick"
    masking: str = "height-correlated"
    channel_amplitudes: str = "shared"
    spectral: str = "effective"
    wavelengths: tuple[float, float, float] = DEFAULT_WAVELENGTHS
    ndf_mixture: tuple[tuple[float, float], ...] | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "parameters", MappingProxyType(dict(self.parameters)))

    @property
    def spec(self) -> ModelSpec:
        """The preset's model specification."""
        return ModelSpec.parse(
            self.model,
            fresnel=self.fresnel,
            masking=self.masking,
            channel_amplitudes=self.channel_amplitudes,
            spectral=self.spectral,
            wavelengths=self.wavelengths,
        )

    def truth(
        self, *, noise: float | None = None, seed: int | None = None, convention: str = "centre"
    ) -> dict:
        """The truth dict of this preset (with optional noise and seed overrides)."""
        spec = self.spec
        truth = _truth_dict(
            spec,
            {n: float(self.parameters[n]) for n in spec.parameter_names},
            noise=self.noise if noise is None else noise,
            seed=self.seed if seed is None else seed,
            convention=convention,
            preset=self.name,
        )
        if self.ndf_mixture is not None:
            truth["ndf_mixture"] = [[float(w), float(a)] for w, a in self.ndf_mixture]
        return truth


def _rgb(name: str, values: Iterable[float]) -> dict[str, float]:
    return {f"{name}_{c}": float(v) for c, v in zip("RGB", values, strict=True)}


def mixture_d(mixture: Iterable[tuple[float, float]], cos_h: np.ndarray) -> np.ndarray:
    """D of a normalised GGX mixture ``[(weight, alpha), ...]`` at ``cos_h`` (1/sr)."""
    from bayesbrdf.physics.ndf import ggx_d

    out = np.zeros(np.shape(cos_h))
    for w, a in mixture:
        out = out + float(w) * ggx_d(cos_h, float(a))
    return out


def mixture_coefficients(mixture: Iterable[tuple[float, float]], n_knots: int) -> np.ndarray:
    """The spline coefficients (K − 1,) closest to log D of a GGX mixture (least squares)."""
    from bayesbrdf.physics.tabulated import spline_ndf

    return spline_ndf(n_knots).fit(lambda th: np.log(mixture_d(mixture, np.cos(th))))


def _check_mixture(mixture: object, spec: ModelSpec, where: str) -> tuple:
    if spec.specular != "tabulated":
        raise BadInput(f"{where}: 'ndf_mixture' needs the tabulated NDF, not {spec.specular}")
    ok = isinstance(mixture, list | tuple) and len(mixture) > 0
    lobes = []
    for lobe in mixture if isinstance(mixture, list | tuple) else ():
        if not (isinstance(lobe, list | tuple) and len(lobe) == 2):
            ok = False
            break
        w, a = lobe
        if isinstance(w, bool) or isinstance(a, bool) or not isinstance(w, int | float):
            ok = False
            break
        if not isinstance(a, int | float) or not (0 < w <= 1 and 0 < a <= 1):
            ok = False
            break
        lobes.append((float(w), float(a)))
    if not ok or abs(sum(w for w, _ in lobes) - 1.0) > 1e-9:
        raise BadInput(
            f"{where}: 'ndf_mixture' must be a list of [weight, alpha] with weights in (0, 1] "
            "summing to 1 and alpha in (0, 1], e.g. [[0.6, 0.05], [0.4, 0.3]]"
        )
    return tuple(lobes)


#: The GGX mixture the ``two-lobe-diffraction`` preset's spline NDF is fitted to.
TWO_LOBES = ((0.6, 0.05), (0.4, 0.3))

_METAL_LIKE = {
    **_rgb("kd", (0.02, 0.015, 0.01)),
    "alpha": 0.08,
    "ks": 1.0,
    **_rgb("F0", (0.9, 0.7, 0.5)),
}

#: The built-in synthetic materials, by name.
PRESETS: dict[str, Preset] = {
    p.name: p
    for p in (
        Preset(
            name="metal-diffraction",
            description="conductor-like Schlick metal with a strong wavelength-consistent "
            "diffraction lobe (knee b f = 1 at f = 0.5 µm⁻¹, inside the observed f range)",
            model="lambert+ggx+diffraction",
            parameters={**_METAL_LIKE, "psd_A": 5.0, "psd_b": 2.0, "psd_c": 2.5},
            noise=0.02,
            seed=101,
        ),
        Preset(
            name="plastic",
            description="diffuse plastic, dielectric-like Schlick F0 = 0.04, weak diffraction",
            model="lambert+ggx+diffraction",
            parameters={
                **_rgb("kd", (0.55, 0.40, 0.30)),
                "alpha": 0.15,
                "ks": 1.0,
                **_rgb("F0", (0.04, 0.04, 0.04)),
                "psd_A": 0.05,
                "psd_b": 1.0,
                "psd_c": 2.0,
            },
            noise=0.015,
            seed=102,
        ),
        Preset(
            name="metal-no-diffraction",
            description="the metal without any diffraction lobe (Lambert + GGX only)",
            model="lambert+ggx",
            parameters={**_METAL_LIKE, "alpha": 0.1},
            noise=0.01,
            seed=103,
        ),
        Preset(
            name="wavelength-free",
            description="the metal with an achromatic lobe: the same S(x/λ_G) in every "
            "channel (H_0)",
            model="lambert+ggx+diffraction-achromatic",
            parameters={**_METAL_LIKE, "psd_A": 5.0, "psd_b": 2.0, "psd_c": 2.5},
            noise=0.02,
            seed=104,
        ),
        Preset(
            name="wavelength-inconsistent",
            description="per-channel PSDs breaking H_λ and H_0: b_R/b_G = 2, b_B/b_G = 0.5 "
            "(H_λ: 1, H_0: 1.23 and 0.84)",
            model="lambert+ggx+diffraction-free",
            parameters={
                **_METAL_LIKE,
                **_rgb("psd_A", (4.0, 5.0, 6.0)),
                **_rgb("psd_b", (4.0, 2.0, 1.0)),
                **_rgb("psd_c", (2.0, 2.5, 3.0)),
            },
            noise=0.02,
            seed=105,
        ),
        Preset(
            name="two-lobe-diffraction",
            description="the metal with a two-lobe NDF (the spline closest to 0.6 GGX(0.05) + "
            "0.4 GGX(0.3): neither GGX nor Beckmann; masking from its own D) and diffraction",
            model="lambert+tabulated+diffraction",
            parameters={
                **_rgb("kd", (0.02, 0.015, 0.01)),
                "ks": 1.0,
                **_rgb("F0", (0.9, 0.7, 0.5)),
                # mixture_coefficients(TWO_LOBES, 10) to 1e-6 (tested).
                **{
                    f"ndf_c{k}": c
                    for k, c in enumerate(
                        (0.245489, -0.093347, -3.880637, -4.871162, -6.413834)
                        + (-7.576355, -8.493164, -8.696079, -8.71652),
                        start=1,
                    )
                },
                "ndf_tau": 1.0,
                "psd_A": 5.0,
                "psd_b": 2.0,
                "psd_c": 2.5,
            },
            noise=0.02,
            seed=107,
        ),
        Preset(
            name="sharp",
            description="a polished metal, α = 2e-3, with a moderate diffraction lobe",
            model="lambert+ggx+diffraction",
            parameters={
                **_rgb("kd", (0.05, 0.05, 0.05)),
                "alpha": 2e-3,
                "ks": 0.2,
                **_rgb("F0", (0.9, 0.85, 0.8)),
                "psd_A": 1.0,
                "psd_b": 3.0,
                "psd_c": 2.0,
            },
            noise=0.01,
            seed=106,
        ),
    )
}


def _truth_dict(
    spec: ModelSpec,
    parameters: Mapping[str, float],
    *,
    noise: float,
    seed: int,
    convention: str,
    preset: str | None = None,
) -> dict:
    truth: dict = {}
    if preset is not None:
        truth["preset"] = preset
    model = spec.to_dict()
    truth.update({k: model[k] for k in MODEL_OPTION_KEYS if k in model})
    truth.update(
        convention=convention,
        noise=float(noise),
        seed=int(seed),
        parameters={n: float(parameters[n]) for n in spec.parameter_names},
    )
    return truth


def _preset(name: str) -> Preset:
    try:
        return PRESETS[name]
    except KeyError:
        raise BadInput(
            f"unknown synthetic preset {name!r}; valid presets: {', '.join(PRESETS)}"
        ) from None


def preset_truth(name: str) -> dict:
    """The truth dict of a preset with its own noise and seed (bin convention ``centre``).

    Raises
    ------
    BadInput
        For an unknown preset (the message lists the valid ones).
    """
    return _preset(name).truth()


def _check_noise_seed(noise: object, seed: object, where: str) -> tuple[float, int]:
    if isinstance(noise, bool) or not isinstance(noise, int | float) or not math.isfinite(noise):
        raise BadInput(f"{where}: noise must be a finite number >= 0, got {noise!r}")
    if noise < 0:
        raise BadInput(f"{where}: noise must be >= 0 (a log-normal sigma), got {noise}")
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise BadInput(f"{where}: seed must be a non-negative integer, got {seed!r}")
    return float(noise), int(seed)


def check_parameter_values(params: Mapping, where: str) -> dict[str, float]:
    """Parameters as floats; BadInput naming the first one that is not a real number."""
    out = {}
    for name, value in params.items():
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise BadInput(f"{where}: parameter {name!r} must be a number, got {value!r}")
        out[str(name)] = float(value)
    return out


def spec_from_truth(truth: Mapping, where: str = "truth") -> ModelSpec:
    """The ModelSpec a truth / params dict describes (``model`` required)."""
    if "model" not in truth:
        raise BadInput(f'{where}: no \'model\' key; give e.g. "model": "lambert+ggx"')
    opts = {k: truth[k] for k in MODEL_OPTION_KEYS if k != "model" and k in truth}
    if "wavelengths" in opts:
        w = opts["wavelengths"]
        if not isinstance(w, list | tuple) or len(w) != 3:
            raise BadInput(f"{where}: 'wavelengths' must be a list of three values in µm")
        named = check_parameter_values(
            dict(zip(("lambda_R", "lambda_G", "lambda_B"), w, strict=True)), where
        )
        opts["wavelengths"] = tuple(named.values())
    try:
        return ModelSpec.parse(str(truth["model"]), **opts)
    except BadInput as e:
        raise BadInput(f"{where}: {e}") from None
    except TypeError as e:  # a wrongly typed option
        raise BadInput(f"{where}: bad model option ({e})") from None


def _grid_table(
    spec: ModelSpec,
    params: Mapping[str, float],
    noise: float,
    seed: int,
    convention: str,
    provenance: dict,
    mixture: tuple | None = None,
) -> BRDFTable:
    if convention not in CONVENTIONS:
        raise BadInput(f"unknown bin convention {convention!r}; use one of {CONVENTIONS}")
    theta_h, theta_d, phi_d = bin_angles(convention)
    th, td, pd = theta_h[:, None, None], theta_d[None, :, None], phi_d[None, None, :]
    if mixture is None:
        rho = evaluate(spec, params, th, td, pd)
    else:
        rho = _mixture_rho(spec, params, mixture, th, td, pd)
    above = both_above_horizon(th, td, pd)
    if noise > 0:
        z = np.random.default_rng(seed).standard_normal(rho.shape)
        rho = rho * np.exp(noise * z - 0.5 * noise * noise)
    mask = np.broadcast_to(above[..., None], rho.shape).copy()
    values = np.where(mask, rho, 0.0)
    if not np.all(np.isfinite(values)):
        raise BadInput("the model gives non-finite values on the MERL grid; check parameters")
    return BRDFTable(values=values, mask=mask, convention=convention, provenance=provenance)


def _mixture_rho(
    spec: ModelSpec,
    params: Mapping[str, float],
    mixture: tuple[tuple[float, float], ...],
    th: np.ndarray,
    td: np.ndarray,
    pd: np.ndarray,
) -> np.ndarray:
    """ρ of a model whose specular D is a GGX mixture, with the mixture's own masking."""
    from bayesbrdf.physics.fresnel import fresnel_schlick
    from bayesbrdf.physics.geometry import cos_theta_io
    from bayesbrdf.physics.lobes import evaluate_components
    from bayesbrdf.physics.tabulated import TabulatedNdf, g_over_4cc

    if spec.fresnel != "schlick":
        raise BadInput("'ndf_mixture' truths use a Schlick Fresnel")
    parts = evaluate_components(spec, params, th, td, pd)
    shape = parts["specular"].shape
    ci, co = (np.broadcast_to(c, shape[:-1]) for c in cos_theta_io(th, td, pd))
    above = (ci > 0.0) & (co > 0.0)
    ci_s, co_s = np.where(above, ci, 1.0), np.where(above, co, 1.0)
    tab = TabulatedNdf.from_function(lambda c: mixture_d(mixture, c), normalise=False)
    gm = g_over_4cc(ci_s, co_s, tab.c_lambda(ci_s), tab.c_lambda(co_s), spec.masking)
    d = mixture_d(mixture, np.cos(np.broadcast_to(th, shape[:-1])))
    f0 = np.array([float(params[f"F0_{c}"]) for c in "RGB"])
    f = fresnel_schlick(np.cos(np.broadcast_to(td, shape[:-1]))[..., None], f0)
    parts["specular"] = np.where(above, float(params["ks"]) * d * gm, 0.0)[..., None] * f
    total = np.zeros(shape)
    for v in parts.values():
        total += v
    return total


def table_from_truth(
    truth: Mapping,
    *,
    noise: float | None = None,
    seed: int | None = None,
    convention: str | None = None,
    where: str = "truth",
) -> BRDFTable:
    """Synthesise the MERL-grid table a truth dict describes.

    Parameters
    ----------
    truth : mapping
        Keys of :data:`TRUTH_KEYS`; ``model`` and ``parameters`` are required, ``noise``
        defaults to 0, ``seed`` to 0 and ``convention`` to ``centre``.
    noise, seed, convention : optional
        Override the truth's values.
    where : str
        Where the truth came from, for error messages (e.g. the file name).

    Returns
    -------
    BRDFTable
        Provenance ``{"kind": "synthetic", "preset": truth.get("preset"), "truth": ...}``
        where ``truth`` is the complete, normalised truth dict (overrides applied).

    Raises
    ------
    BadInput
        For unknown keys, a bad model, a missing, unknown or out-of-range parameter, or a
        bad noise level or seed.
    """
    unknown = sorted(set(truth) - set(TRUTH_KEYS))
    if unknown:
        raise BadInput(f"{where}: unknown key {unknown[0]!r}; valid keys: {', '.join(TRUTH_KEYS)}")
    spec = spec_from_truth(truth, where)
    raw_params = truth.get("parameters")
    if not isinstance(raw_params, Mapping):
        raise BadInput(f"{where}: 'parameters' must be an object of name: value")
    params = check_parameter_values(raw_params, where)
    spec.check_parameters(params, where=where)
    noise, seed = _check_noise_seed(
        truth.get("noise", 0.0) if noise is None else noise,
        truth.get("seed", 0) if seed is None else seed,
        where,
    )
    convention = truth.get("convention", "centre") if convention is None else convention
    full = _truth_dict(
        spec, params, noise=noise, seed=seed, convention=convention, preset=truth.get("preset")
    )
    mixture = None
    if "ndf_mixture" in truth:
        mixture = _check_mixture(truth["ndf_mixture"], spec, where)
        full["ndf_mixture"] = [list(lobe) for lobe in mixture]
    provenance = {"kind": "synthetic", "preset": truth.get("preset"), "truth": full}
    return _grid_table(spec, params, noise, seed, convention, provenance, mixture)


def synthetic_table(
    preset: str, *, noise: float | None = None, seed: int | None = None, convention: str = "centre"
) -> BRDFTable:
    """The table of a synthetic preset (the ``synthetic:PRESET`` source).

    Parameters
    ----------
    preset : str
        A name of :data:`PRESETS`.
    noise, seed : optional
        Override the preset's noise level and seed.
    convention : {"centre", "lower"}
        Bin convention of the angles the model is evaluated at.

    Raises
    ------
    BadInput
        For an unknown preset (listing the valid ones) or a bad noise level or seed.
    """
    p = _preset(preset)
    return table_from_truth(
        p.truth(convention=convention), noise=noise, seed=seed, where=f"synthetic:{preset}"
    )


def read_params_file(path: str | os.PathLike) -> dict:
    """Read a truth / params JSON file (an object with at least ``parameters``).

    Raises
    ------
    BadInput
        For a missing or unreadable file, invalid JSON, a non-object, a missing or non-object
        ``parameters``, or an unknown key.
    """
    path = Path(path)
    if not path.is_file():
        raise BadInput(f"{path}: no such file; give a params JSON file")
    try:
        doc = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError) as e:
        raise BadInput(f"{path}: cannot read: {e}") from None
    except json.JSONDecodeError as e:
        raise BadInput(f"{path}: invalid JSON at line {e.lineno}: {e.msg}") from None
    if not isinstance(doc, dict):
        raise BadInput(f"{path}: expected a JSON object with a 'parameters' object")
    if not isinstance(doc.get("parameters"), dict):
        raise BadInput(f"{path}: no 'parameters' object; write {{\"parameters\": {{...}}}}")
    unknown = sorted(set(doc) - set(TRUTH_KEYS))
    if unknown:
        raise BadInput(f"{path}: unknown key {unknown[0]!r}; valid keys: {', '.join(TRUTH_KEYS)}")
    return doc
