"""Lit spheres, as in the 2015 paper's figure 2(b): measured beside the model (and its sd).

The camera is orthographic, along +z, looking down at a unit sphere; every pixel inside the
disk sees the surface point with normal ``n = (x, y, sqrt(1 − x² − y²))`` and the view
direction ``v = (0, 0, 1)``. A directional light comes from ``l = (sin θ cos φ, sin θ sin φ,
cos θ)`` (θ from the view axis, φ from +x toward +y, image x to the right and y up). Each
pixel expresses ``wi = l`` and ``wo = v`` in a tangent frame of its normal and shows the
radiance ``ρ(wi, wo) cos θi`` (unit irradiance at normal incidence).

- *Measured*: the table's bin that MERL's own reader would look up,
  :func:`bayesbrdf.physics.geometry.merl_indices` of (wi, wo); bins the table does not hold (masked)
  are black.
- *Model*: a plan compiled on the scene of the lit, visible pixels only
  (:class:`~bayesbrdf.evaluation.plan.DirectionScene`), at the posterior-mean parameters of a
  run, or at the generating parameters of a synthetic source; with a run, also the posterior sd
  of the rendered radiance over a few posterior draws.

Both spheres are tone-mapped the same way: one exposure that maps the measured sphere's 99th
percentile (over lit pixels and channels) to 1, clipping, then the sRGB transfer curve. The sd
image uses the same curve with its own exposure (its own 99th percentile), reported as a gain
relative to the spheres'.
"""

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from bayesbrdf.core.errors import BadInput
from bayesbrdf.core.table import BRDFTable
from bayesbrdf.physics.geometry import merl_indices
from bayesbrdf.physics.model import ModelSpec

__all__ = [
    "DEFAULT_LIGHTS",
    "DEFAULT_SIZE",
    "EXPOSURE_PERCENTILE",
    "Rendering",
    "check_lights",
    "light_direction",
    "local_directions",
    "lookup_measured",
    "render_spheres",
    "sphere_normals",
    "srgb_encode",
    "tangent_frame",
    "tonemap",
]

#: Default light: 45° from the view axis, from the right (+x).
DEFAULT_LIGHTS: tuple[tuple[float, float], ...] = ((45.0, 0.0),)
#: Default sphere diameter in pixels.
DEFAULT_SIZE = 256
#: Percentile of the measured sphere's lit pixels that the exposure maps to 1.
EXPOSURE_PERCENTILE = 99.0
_MAX_SIZE = 2048
_MIN_SIZE = 8


def check_lights(lights: Sequence[Sequence[float]]) -> tuple[tuple[float, float], ...]:
    """Validate light angles ``(θ, φ)`` in degrees; θ in [0, 90), φ finite.

    Raises
    ------
    BadInput
        For an empty list, a pair that is not two finite numbers, or θ outside [0, 90).
    """
    out = []
    for pair in lights:
        if len(pair) != 2:
            raise BadInput(f"light angles {pair!r}: give two numbers θ,φ in degrees")
        theta, phi = (float(v) for v in pair)
        if not (np.isfinite(theta) and np.isfinite(phi)):
            raise BadInput(f"light angles {theta:g},{phi:g}: must be finite")
        if not 0.0 <= theta < 90.0:
            raise BadInput(f"light angle θ = {theta:g}°: must be in [0, 90) (from the view axis)")
        out.append((theta, phi))
    if not out:
        raise BadInput("no light given; give at least one (θ, φ) pair, e.g. (45, 0)")
    return tuple(out)


def light_direction(theta_deg: float, phi_deg: float) -> np.ndarray:
    """World direction (3,) toward a light at (θ, φ) degrees (θ from +z, φ from +x)."""
    t, p = np.radians(theta_deg), np.radians(phi_deg)
    return np.array([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)])


def sphere_normals(size: int) -> tuple[np.ndarray, np.ndarray]:
    """Normals of an orthographic view of the unit sphere, ``size`` × ``size`` pixels.

    Pixel centres span (−1, 1) in x (left to right) and y (bottom to top: row 0 is the top).

    Returns
    -------
    normals : numpy.ndarray
        (size, size, 3) unit normals, 0 outside the disk.
    inside : numpy.ndarray
        (size, size) bool, pixel centres strictly inside the disk with ``n·v > 0``.
    """
    c = (np.arange(size) + 0.5) / size * 2.0 - 1.0
    x, y = np.meshgrid(c, -c)  # row 0 = top (y = +1)
    r2 = x * x + y * y
    inside = r2 < 1.0
    z = np.sqrt(np.clip(1.0 - r2, 0.0, None))
    inside &= z > 0.0
    n = np.stack([x, y, z], axis=-1) * inside[..., None]
    return n, inside


def tangent_frame(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """An orthonormal tangent frame ``(t, b)`` of unit normals (..., 3), ``t × b = n``.

    Duff et al. 2017 ("Building an orthonormal basis, revisited"), branch-free and continuous
    except across ``n_z = 0``; the BRDF is isotropic, so any tangent gives the same image.
    """
    nx, ny, nz = n[..., 0], n[..., 1], n[..., 2]
    sign = np.where(nz >= 0.0, 1.0, -1.0)
    a = -1.0 / (sign + nz)
    b = nx * ny * a
    t = np.stack([1.0 + sign * nx * nx * a, sign * b, -sign * nx], axis=-1)
    bt = np.stack([b, sign + ny * ny * a, -ny], axis=-1)
    return t, bt


def local_directions(normals: np.ndarray, light: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``wi = l`` and ``wo = v = (0, 0, 1)`` in each normal's tangent frame, (..., 3) each."""
    t, b = tangent_frame(normals)
    view = np.array([0.0, 0.0, 1.0])

    def local(w: np.ndarray) -> np.ndarray:
        return np.stack([t @ w, b @ w, normals @ w], axis=-1)

    return local(np.asarray(light, dtype=float)), local(view)


def lookup_measured(table: BRDFTable, wi: np.ndarray, wo: np.ndarray) -> tuple[np.ndarray, ...]:
    """ρ of direction pairs as MERL's reader looks it up: the bin :func:`merl_indices` gives.

    Returns
    -------
    rho : numpy.ndarray
        (n, 3) in 1/sr; 0 where the bin is masked.
    valid : numpy.ndarray
        (n, 3) bool, the table's mask at those bins.
    """
    ih, id_, ip = merl_indices(wi, wo)
    valid = table.mask[ih, id_, ip]
    rho = np.where(valid, table.values[ih, id_, ip], 0.0)
    return rho, valid


def srgb_encode(linear: np.ndarray) -> np.ndarray:
    """The sRGB transfer curve (IEC 61966-2-1) of linear values in [0, 1]."""
    x = np.clip(linear, 0.0, 1.0)
    y = np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1.0 / 2.4) - 0.055)
    return np.where(x >= 1.0, 1.0, y)  # 1.055 - 0.055 rounds to 1 - 1e-16


def tonemap(radiance: np.ndarray, exposure: float) -> np.ndarray:
    """``srgb_encode(exposure · radiance)``: values in [0, 1]."""
    return srgb_encode(np.asarray(radiance, dtype=float) * exposure)


def _exposure(values: np.ndarray) -> float:
    """1 / the :data:`EXPOSURE_PERCENTILE` percentile of positive values (1 if none)."""
    v = values[np.isfinite(values) & (values > 0.0)]
    if v.size == 0:
        return 1.0
    p = float(np.percentile(v, EXPOSURE_PERCENTILE))
    return 1.0 / p if p > 0.0 else 1.0


@dataclass(frozen=True, eq=False)
class Rendering:
    """Lit spheres, one row per light; radiance arrays in linear units (1/sr × cos θi).

    Attributes
    ----------
    measured, model : numpy.ndarray
        (L, N, N, 3) radiance.
    sd : numpy.ndarray or None
        (L, N, N, 3) posterior sd of the model radiance (None without a posterior).
    lit : numpy.ndarray
        (L, N, N) bool, visible pixels with ``n·l > 0`` (the only ones evaluated).
    measured_valid : numpy.ndarray
        (L, N, N) bool, lit pixels whose MERL bin is valid in every channel.
    lights : tuple of (float, float)
        (θ, φ) of each row, degrees.
    exposure : float
        The spheres' exposure (1 / the measured 99th percentile).
    sd_exposure : float
        The sd image's own exposure.
    model_label : str
        What the model image shows (``"posterior mean"`` or ``"truth"``).
    source : str
        The measured source.
    n_draws : int
        Posterior draws behind ``sd`` (0 without).
    """

    measured: np.ndarray
    model: np.ndarray
    sd: np.ndarray | None
    lit: np.ndarray
    measured_valid: np.ndarray
    lights: tuple[tuple[float, float], ...]
    exposure: float
    sd_exposure: float
    model_label: str
    source: str = ""
    n_draws: int = 0

    @property
    def size(self) -> int:
        """Sphere diameter in pixels."""
        return int(self.measured.shape[1])

    @property
    def panels(self) -> tuple[str, ...]:
        """Column names, left to right."""
        return ("measured", "model", "sd") if self.sd is not None else ("measured", "model")

    def images(self) -> dict[str, np.ndarray]:
        """Tone-mapped (L, N, N, 3) images in [0, 1], by panel name."""
        out = {
            "measured": tonemap(self.measured, self.exposure),
            "model": tonemap(self.model, self.exposure),
        }
        if self.sd is not None:
            out["sd"] = tonemap(self.sd, self.sd_exposure)
        return out

    def composite(self) -> np.ndarray:
        """One (L·N, P·N, 3) uint8 image: lights down, panels across (no gaps, no labels)."""
        imgs = self.images()
        rows = [
            np.concatenate([imgs[p][i] for p in self.panels], axis=1)
            for i in range(len(self.lights))
        ]
        return np.round(np.concatenate(rows, axis=0) * 255.0).astype(np.uint8)

    def relative_difference(self) -> np.ndarray:
        """Per pixel ``Σ_c |model − measured| / Σ_c measured`` over ``measured_valid`` pixels."""
        sel = self.measured_valid & (self.measured.sum(axis=-1) > 0.0)
        diff = np.abs(self.model - self.measured).sum(axis=-1)
        return diff[sel] / self.measured.sum(axis=-1)[sel]

    def summary(self) -> dict:
        """JSON-ready figures: size, lights, exposure, pixel counts, model-vs-measured."""
        rel = self.relative_difference()
        return {
            "size": self.size,
            "shape": list(self.composite_shape),
            "panels": list(self.panels),
            "lights": [{"theta": t, "phi": p} for t, p in self.lights],
            "model": self.model_label,
            "exposure": self.exposure,
            "sd_gain": self.sd_exposure / self.exposure if self.sd is not None else None,
            "n_draws": self.n_draws,
            "lit_pixels": int(self.lit.sum()),
            "masked_pixels": int((self.lit & ~self.measured_valid).sum()),
            "median_relative_difference": float(np.median(rel)) if rel.size else None,
        }

    @property
    def composite_shape(self) -> tuple[int, int, int]:
        """Shape of :meth:`composite`: (L·N, P·N, 3)."""
        n = self.size
        return (len(self.lights) * n, len(self.panels) * n, 3)


def render_spheres(
    table: BRDFTable,
    spec: ModelSpec,
    theta: np.ndarray,
    *,
    draws: np.ndarray | None = None,
    lights: Sequence[Sequence[float]] = DEFAULT_LIGHTS,
    size: int = DEFAULT_SIZE,
    model_label: str = "posterior mean",
) -> Rendering:
    """Render the measured table and a model on spheres under directional lights.

    Parameters
    ----------
    table : BRDFTable
        The measured source.
    spec : ModelSpec
        The model (``auto`` resolved).
    theta : numpy.ndarray
        (P,) model parameters in the order of ``spec.parameter_names``.
    draws : numpy.ndarray, optional
        (S, P) posterior draws; their rendered radiance's sd is the third image.
    lights : sequence of (θ, φ)
        Light angles in degrees, one row of spheres each.
    size : int
        Sphere diameter in pixels (8 to 2048).
    model_label : str
        What ``theta`` is, for titles.

    Returns
    -------
    Rendering

    Raises
    ------
    BadInput
        For a bad size or light, or parameters the model refuses.
    """
    from bayesbrdf.evaluation.plan import DirectionScene, compile_plan

    lights = check_lights(lights)
    if not (isinstance(size, int | np.integer) and _MIN_SIZE <= size <= _MAX_SIZE):
        raise BadInput(f"size {size}: must be an integer from {_MIN_SIZE} to {_MAX_SIZE} pixels")
    names = spec.parameter_names
    theta = np.asarray(theta, dtype=float).reshape(1, -1)
    if theta.shape[1] != len(names):
        raise BadInput(f"theta has {theta.shape[1]} values for the {len(names)} parameters")
    spec.check_parameters(dict(zip(names, theta[0].tolist(), strict=True)), where="model")

    normals, inside = sphere_normals(size)
    n_l = len(lights)
    shape = (n_l, size, size, 3)
    measured, model = np.zeros(shape), np.zeros(shape)
    sd = np.zeros(shape) if draws is not None else None
    lit = np.zeros(shape[:3], dtype=bool)
    valid = np.zeros(shape[:3], dtype=bool)
    for i, (t_deg, p_deg) in enumerate(lights):
        light = light_direction(t_deg, p_deg)
        on = inside & (normals @ light > 0.0)
        wi, wo = local_directions(normals[on], light)
        cos_i = wi[:, 2:3]
        rho, ok = lookup_measured(table, wi, wo)
        measured[i][on] = rho * cos_i
        plan = compile_plan(spec, DirectionScene.from_directions(wi, wo))
        model[i][on] = plan.evaluate(theta)[0] * cos_i
        if sd is not None:  # i.e. draws is not None
            rad = plan.evaluate(np.asarray(draws, dtype=float)) * cos_i[None]
            sd[i][on] = rad.std(axis=0)
        lit[i] = on
        valid[i][on] = ok.all(axis=1)

    exposure = _exposure(measured[valid])
    sd_exposure = _exposure(sd[lit]) if sd is not None else exposure
    return Rendering(
        measured=measured,
        model=model,
        sd=sd,
        lit=lit,
        measured_valid=valid,
        lights=lights,
        exposure=exposure,
        sd_exposure=sd_exposure,
        model_label=model_label,
        source=table.name,
        n_draws=0 if draws is None else int(np.asarray(draws).shape[0]),
    )
