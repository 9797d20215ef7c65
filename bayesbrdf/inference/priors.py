"""Named priors per parameter, their sampling coordinates, and TOML overrides (DESIGN §6).

Every sampled parameter (DESIGN §2.6) has a default prior, wide but proper. A TOML file can
override any of them::

    [priors.alpha]
    kind = "loguniform"
    low = 1e-4
    high = 1

Kinds and their parameters:

============  ===========================  ==========================================
kind          keys                         density on its support
============  ===========================  ==========================================
uniform       low, high                    1 / (high - low) on [low, high]
loguniform    low, high (0 < low)          1 / (x log(high / low)) on [low, high]
normal        mu, sigma                    Normal(mu, sigma) on the real line
halfnormal    sigma                        2 Normal(0, sigma) on [0, inf)
truncnormal   mu, sigma, low, high         Normal(mu, sigma) restricted to [low, high]
exponential   mu, low (default 0)          exp(-(x - low) / mu) / mu on [low, inf)
============  ===========================  ==========================================

``truncnormal`` bounds may be infinite (TOML ``inf``, ``-inf``); all other bounds must be finite.
``exponential`` (mean ``mu``, shifted by ``low``) exists for Student-t's ``nu``.

Sampling coordinates. The sampler works in unbounded coordinates ``z`` (DESIGN §6), as Stan
does, so that no walker, optimiser or surrogate meets a wall of the support:

- ``logit`` for a bounded support ``[low, high]``: ``x = low + (high − low) expit(z)``, or for a
  ``loguniform`` prior the same in ``log x``, ``x = low (high/low)^expit(z)``. Used by every
  bounded prior (``uniform``: kd, F0, c, eta, n, k; ``loguniform``: alpha, ks, psd_A, psd_b;
  bounded ``truncnormal``). A posterior piled against a bound (F0 → 0 where the lobe is weak,
  psd_A at its floor when the lobe is off) is then an exponential tail in ``z`` instead of a
  density that rises up to a wall, which stretch moves overshoot and a quadratic surrogate
  cannot follow.
- ``log``: ``x = shift + exp(z)``, for a support ``[low, inf)`` (``halfnormal``,
  ``exponential``, half-bounded ``truncnormal``; shift = ``low``).
- ``identity``: ``z = x``, for ``normal``, the ``rw2`` coefficients and a support
  ``(−inf, high]``.

:meth:`PriorSet.log_prior` returns the log density of ``z``, i.e. the prior of ``x`` plus the
log-Jacobian ``log |dx/dz|`` (= ``z`` for log coordinates; ``log (high − low) + log expit(z) +
log expit(−z)``, plus ``log x`` on the log scale, for logit coordinates), so that sampling ``z``
from it gives ``x`` distributed as the prior. It is ``-inf`` for NaN or infinite ``z`` and
outside the support, and never NaN. A value exactly on a bound maps to a ``z`` within
:data:`LOGIT_EDGE` of the interval's end (``|z| ≈ 27.6``), so that a start on a bound is usable.

Default priors (DESIGN §6; wavelength ratios and ``nu`` are this module's choice):

- ``kd_*`` uniform [0, 1]; ``alpha`` loguniform [1e-4, 1]; ``ks`` loguniform [1e-3, 100]
- ``F0_*`` uniform [0, 1]; ``n_*`` uniform [0.05, 5]; ``k_*`` uniform [0, 10];
  ``eta`` uniform [1, 3]
- ``psd_A``, ``psd_A_*`` loguniform [1e-6, 1e4] (1/sr; µm⁴ for ``rayleigh-rice`` and
  ``two-scale``, whose c may stay in [0.05, 10]: it integrates the PSD over a finite disc only);
  ``psd_b``, ``psd_b_*`` loguniform [0.01, 500] µm; ``psd_c``, ``psd_c_*`` uniform [0.05, 10],
  or [1.05, 10] with ``rayleigh_rice=True`` (its normalisation and ``sigma_rms`` need c > 1)
- ``lambda_R_over_G`` uniform [0.8, 1.6] and ``lambda_B_over_G`` uniform [0.6, 1.1]: wide
  enough for every effective-wavelength convention of DESIGN §3 (Stiles & Burch 1.226 and
  0.844; sRGB centroids 1.085 and 0.861; D65-weighted 1.113 and 0.840)
- ``sigma0`` halfnormal(0.1); ``nu`` exponential with mean 10 shifted by 2 (support
  [2, inf)) when sampled, otherwise fixed at :data:`DEFAULT_NU` = 4.
- ``tabulated`` NDF (DESIGN §2.7): ``ndf_tau`` halfnormal(``ndf_prior_scale``, the model
  option, default 3) and the coefficients ``ndf_c1`` ... ``ndf_c{K-1}`` one joint prior, kind
  ``rw2`` (identity coordinates): with ``c_0 = 0``, the second differences
  ``c_k − 2 c_{k−1} + c_{k−2}`` (k = 2 … K−1) are independent ``Normal(0, ndf_tau²)`` and the
  slope ``c_1 − c_0`` is ``Normal(slope_mu, slope_sigma²)`` = Normal(0, 8²) (log D of a
  smooth isotropic NDF is flat at θh = 0, and 8 per knot spans its 5–25 fall to 90°), so the
  prior, and with it the posterior, is proper. :class:`PriorSet` forms that joint term
  from the ``rw2`` priors of its names; :meth:`Prior.logpdf` of one ``rw2`` prior is 0 (the
  term belongs to the set). The ``rw2`` priors cannot be overridden in a TOML file; ``ndf_tau``
  can.

Overrides are checked against each parameter's physical domain (e.g. a ``normal`` prior on
``alpha`` would put mass on alpha <= 0 and is refused).
"""

import math
import re
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from bayesbrdf.core.errors import BadInput

#: Default scale of ``ndf_tau``'s half-normal prior; ``ModelSpec.ndf_prior_scale`` defaults to it
#: (``bayesbrdf.physics.model`` imports it from here: this layer sits below the physics).
NDF_PRIOR_SCALE = 3.0

__all__ = [
    "COORDINATES",
    "DEFAULT_NU",
    "LOGIT_EDGE",
    "KINDS",
    "PARAMETER_NAMES",
    "Prior",
    "PriorSet",
    "default_priors",
    "load_priors",
]

#: The Student-t degrees of freedom when ``nu`` is not sampled.
DEFAULT_NU = 4.0
#: A value on a bound of a logit coordinate maps to this fraction of the interval inside it.
LOGIT_EDGE = 1e-12
#: The rule of the sampling coordinates, recorded with every chain (a backend written under
#: another rule holds other coordinates and must not be resumed).
COORDINATES = "bounded: logit (of log x if loguniform); [low, inf): log(x - low); else x"

#: Prior kinds and their (required, optional) keys.
_KEYS: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    "uniform": (("low", "high"), ()),
    "loguniform": (("low", "high"), ()),
    "normal": (("mu", "sigma"), ()),
    "halfnormal": (("sigma",), ()),
    "truncnormal": (("mu", "sigma", "low", "high"), ()),
    "exponential": (("mu",), ("low",)),
    # The joint smoothness prior of a tabulated NDF's coefficients (built by PriorSet only).
    "rw2": (("slope_mu", "slope_sigma"), ()),
}
#: The kinds a priors file may use.
KINDS = tuple(k for k in _KEYS if k != "rw2")
#: The slope prior ``c_1 − c_0 ~ Normal(mu, sigma²)`` of the ``rw2`` coefficients.
RW2_SLOPE = {"slope_mu": 0.0, "slope_sigma": 8.0}
_NDF_C = re.compile(r"ndf_c[1-9][0-9]*")

_RGB = ("R", "G", "B")


def _channels(base: str) -> dict[str, str]:
    return {f"{base}_{c}": base for c in _RGB}


#: Every parameter name of DESIGN §2.6 (plus noise), mapped to its base name.
_BASE: dict[str, str] = {
    **_channels("kd"),
    "alpha": "alpha",
    "ks": "ks",
    **_channels("F0"),
    **_channels("n"),
    **_channels("k"),
    "eta": "eta",
    "psd_A": "psd_A",
    **_channels("psd_A"),
    "psd_b": "psd_b",
    **_channels("psd_b"),
    "psd_c": "psd_c",
    **_channels("psd_c"),
    "lambda_R_over_G": "lambda_R_over_G",
    "lambda_B_over_G": "lambda_B_over_G",
    "sigma0": "sigma0",
    "nu": "nu",
    "ndf_tau": "ndf_tau",
}
#: The fixed parameter names (plus ``ndf_c1``, ``ndf_c2``, ... of a tabulated NDF).
PARAMETER_NAMES = tuple(_BASE)


def _base_of(name: str) -> str | None:
    """Base name of a parameter (``kd_R`` -> ``kd``, ``ndf_c3`` -> ``ndf_c``), None if unknown."""
    if _NDF_C.fullmatch(name):
        return "ndf_c"
    return _BASE.get(name)


#: Default prior per base name, as (kind, params).
_DEFAULTS: dict[str, tuple[str, dict[str, float]]] = {
    "kd": ("uniform", {"low": 0.0, "high": 1.0}),
    "alpha": ("loguniform", {"low": 1e-4, "high": 1.0}),
    "ks": ("loguniform", {"low": 1e-3, "high": 100.0}),
    "F0": ("uniform", {"low": 0.0, "high": 1.0}),
    "n": ("uniform", {"low": 0.05, "high": 5.0}),
    "k": ("uniform", {"low": 0.0, "high": 10.0}),
    "eta": ("uniform", {"low": 1.0, "high": 3.0}),
    "psd_A": ("loguniform", {"low": 1e-6, "high": 1e4}),
    "psd_b": ("loguniform", {"low": 0.01, "high": 500.0}),
    "psd_c": ("uniform", {"low": 0.05, "high": 10.0}),
    "lambda_R_over_G": ("uniform", {"low": 0.8, "high": 1.6}),
    "lambda_B_over_G": ("uniform", {"low": 0.6, "high": 1.1}),
    "sigma0": ("halfnormal", {"sigma": 0.1}),
    "nu": ("exponential", {"mu": 10.0, "low": 2.0}),
    "ndf_tau": ("halfnormal", {"sigma": NDF_PRIOR_SCALE}),
    "ndf_c": ("rw2", RW2_SLOPE),
}
_RAYLEIGH_RICE_C = ("uniform", {"low": 1.05, "high": 10.0})

#: Physical domain per base name, (low, low_inclusive, high): the ranges ModelSpec.check_parameters
#: enforces, plus sigma0 and nu. A prior may not put mass outside.
_DOMAIN: dict[str, tuple[float, bool, float]] = {
    "kd": (0.0, True, math.inf),
    "alpha": (0.0, False, math.inf),
    "ks": (0.0, True, math.inf),
    "F0": (0.0, True, 1.0),
    "n": (0.0, False, math.inf),
    "k": (0.0, True, math.inf),
    "eta": (1.0, True, math.inf),
    "psd_A": (0.0, True, math.inf),
    "psd_b": (0.0, False, math.inf),
    "psd_c": (0.0, False, math.inf),
    "lambda_R_over_G": (0.0, False, math.inf),
    "lambda_B_over_G": (0.0, False, math.inf),
    "sigma0": (0.0, True, math.inf),
    "nu": (0.0, False, math.inf),
    "ndf_tau": (0.0, True, math.inf),
    "ndf_c": (-math.inf, True, math.inf),
}

_LOG_SQRT_2PI = 0.5 * math.log(2.0 * math.pi)


@dataclass(frozen=True)
class Prior:
    """A one-dimensional prior: a kind and its parameters.

    Parameters
    ----------
    kind : str
        One of :data:`KINDS`.
    params : dict of str to float
        The keys the kind takes (module docstring); values are converted to float.

    Raises
    ------
    BadInput
        For an unknown kind, missing or unexpected keys, non-numeric values, or improper
        bounds (low >= high, loguniform low <= 0, sigma <= 0, infinite uniform bounds, ...).

    Examples
    --------
    >>> p = Prior("loguniform", {"low": 1e-4, "high": 1.0})
    >>> p.support
    (0.0001, 1.0)
    >>> p.coordinate
    'log'
    """

    kind: str
    params: dict[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.kind not in _KEYS:
            raise BadInput(f"unknown prior kind {self.kind!r}; valid kinds: {', '.join(KINDS)}")
        required, optional = _KEYS[self.kind]
        extra = sorted(set(self.params) - set(required) - set(optional))
        if extra:
            raise BadInput(
                f"{self.kind} prior takes {', '.join(required + optional)}; "
                f"unexpected {', '.join(extra)}"
            )
        missing = [k for k in required if k not in self.params]
        if missing:
            raise BadInput(
                f"{self.kind} prior needs {', '.join(required)}; missing {', '.join(missing)}"
            )
        values: dict[str, float] = {}
        for key, value in self.params.items():
            if isinstance(value, bool) or not isinstance(value, int | float | np.number):
                raise BadInput(f"{self.kind} prior: {key} must be a number, got {value!r}")
            values[key] = float(value)
        if self.kind == "exponential":
            values.setdefault("low", 0.0)
        object.__setattr__(self, "params", values)
        self._validate()

    def _validate(self) -> None:
        p, kind = self.params, self.kind
        for key, value in p.items():
            if math.isnan(value):
                raise BadInput(f"{kind} prior: {key} is NaN")
            if math.isinf(value) and not (kind == "truncnormal" and key in ("low", "high")):
                raise BadInput(f"{kind} prior: {key} must be finite, got {value}")
        if kind == "rw2" and p["slope_sigma"] <= 0:
            raise BadInput(f"rw2 prior: slope_sigma must be > 0, got {p['slope_sigma']}")
        if "sigma" in p and p["sigma"] <= 0:
            raise BadInput(f"{kind} prior: sigma must be > 0, got {p['sigma']}")
        if kind == "exponential" and p["mu"] <= 0:
            raise BadInput(f"exponential prior: mu (the mean) must be > 0, got {p['mu']}")
        if "high" in p and not p["low"] < p["high"]:
            raise BadInput(
                f"{kind} prior: needs low < high, got low = {p['low']}, high = {p['high']}"
            )
        if kind == "loguniform" and p["low"] <= 0:
            raise BadInput(f"loguniform prior: needs low > 0, got low = {p['low']}")
        if kind == "truncnormal" and not np.isfinite(self._log_mass()):
            raise BadInput(
                f"truncnormal prior: [{p['low']}, {p['high']}] holds no probability mass of "
                f"Normal({p['mu']}, {p['sigma']}); move the bounds or mu"
            )

    # ---- geometry ----------------------------------------------------------------------------

    @property
    def support(self) -> tuple[float, float]:
        """The closed interval ``(low, high)`` outside which the density is zero."""
        p = self.params
        if self.kind in ("normal", "rw2"):
            return (-math.inf, math.inf)
        if self.kind == "halfnormal":
            return (0.0, math.inf)
        if self.kind == "exponential":
            return (p["low"], math.inf)
        return (p["low"], p["high"])

    @property
    def coordinate(self) -> str:
        """Sampling coordinate: ``"logit"``, ``"log"`` or ``"identity"`` (module docstring)."""
        low, high = self.support
        if math.isfinite(low):
            return "logit" if math.isfinite(high) else "log"
        return "identity"

    @property
    def shift(self) -> float:
        """The offset of log coordinates (the lower bound; 0 for other coordinates)."""
        return self.support[0] if self.coordinate == "log" else 0.0

    def _interval(self) -> tuple[float, float, bool]:
        """``(start, width, log_scale)`` of a logit coordinate's interval, in its own scale."""
        low, high = self.support
        if self.kind == "loguniform":
            return math.log(low), math.log(high / low), True
        return low, high - low, False

    def sampler_bounds(self) -> tuple[float, float]:
        """The support in sampling coordinates (useful as optimiser bounds)."""
        return self.support if self.coordinate == "identity" else (-math.inf, math.inf)

    # ---- densities ---------------------------------------------------------------------------

    def _log_mass(self) -> float:
        """Log of the Normal(mu, sigma) mass inside [low, high] (truncnormal only)."""
        from scipy.special import log_ndtr

        p = self.params
        a = (p["low"] - p["mu"]) / p["sigma"]
        b = (p["high"] - p["mu"]) / p["sigma"]
        if a > 0:  # both bounds in the upper tail: reflect for precision
            a, b = -b, -a
        lb, la = float(log_ndtr(b)), float(log_ndtr(a))
        if not la < lb:
            return -math.inf
        return lb + math.log1p(-math.exp(la - lb))

    def logpdf(self, x: np.ndarray | float) -> np.ndarray:
        """Log density in natural units; ``-inf`` outside the support or for NaN/inf input.

        Parameters
        ----------
        x : array_like
            Values of the parameter.

        Returns
        -------
        numpy.ndarray
            Same shape as ``x`` (a 0-d array for a scalar).
        """
        x = np.asarray(x, dtype=float)
        out = np.full(x.shape, -np.inf)
        low, high = self.support
        ok = np.isfinite(x) & (x >= low) & (x <= high)
        xv = x[ok]
        p = self.params
        if self.kind == "uniform":
            out[ok] = -math.log(p["high"] - p["low"])
        elif self.kind == "loguniform":
            out[ok] = -np.log(xv) - math.log(math.log(p["high"] / p["low"]))
        elif self.kind in ("normal", "truncnormal", "halfnormal"):
            # Optimisers probe values so far out (e.g. exp(400) from a log coordinate) that
            # the square overflows: the log density is then -inf, which is right.
            with np.errstate(over="ignore"):
                lp = -0.5 * ((xv - p.get("mu", 0.0)) / p["sigma"]) ** 2
            lp = lp - math.log(p["sigma"]) - _LOG_SQRT_2PI
            if self.kind == "truncnormal":
                lp = lp - self._log_mass()
            out[ok] = lp + (math.log(2.0) if self.kind == "halfnormal" else 0.0)
        elif self.kind == "exponential":
            out[ok] = -math.log(p["mu"]) - (xv - p["low"]) / p["mu"]
        elif self.kind == "rw2":  # the joint term is PriorSet's
            out[ok] = 0.0
        return out

    def to_sampler(self, x: np.ndarray | float) -> np.ndarray:
        """Natural value -> sampling coordinate (no support check; see :class:`PriorSet`)."""
        x = np.asarray(x, dtype=float)
        if self.coordinate == "identity":
            return x.copy()
        with np.errstate(divide="ignore", invalid="ignore"):
            if self.coordinate == "log":
                return np.log(x - self.shift)
            from scipy.special import logit

            start, width, log_scale = self._interval()
            t = ((np.log(x) if log_scale else x) - start) / width
            return logit(np.clip(t, LOGIT_EDGE, 1.0 - LOGIT_EDGE))

    def from_sampler(self, z: np.ndarray | float) -> np.ndarray:
        """Sampling coordinate -> natural value.

        Log and logit coordinates are clipped to the support, so that rounding (e.g. in
        ``exp(log(high))``) never returns a value a ulp outside it.
        """
        z = np.asarray(z, dtype=float)
        if self.coordinate == "identity":
            return z.copy()
        low, high = self.support
        if self.coordinate == "logit":
            from scipy.special import expit

            start, width, log_scale = self._interval()
            v = start + width * expit(z)
            return np.clip(np.exp(v) if log_scale else v, low, high)
        with np.errstate(over="ignore"):
            return np.clip(self.shift + np.exp(z), low, high)

    def logpdf_sampler(self, z: np.ndarray | float) -> np.ndarray:
        """Log density of the sampling coordinate (prior plus log-Jacobian); never NaN."""
        z = np.asarray(z, dtype=float)
        if self.coordinate == "identity":
            return self.logpdf(z)
        out = np.full(z.shape, -np.inf)
        lo, hi = self.sampler_bounds()
        ok = np.isfinite(z) & (z >= lo) & (z <= hi)
        zk = z[ok]
        if self.coordinate == "logit":
            start, width, log_scale = self._interval()
            # log expit(z) + log expit(-z): the interval's share dt/dz, without overflow.
            log_dt = -np.logaddexp(0.0, -zk) - np.logaddexp(0.0, zk)
            if self.kind in ("uniform", "loguniform"):  # prior × Jacobian = dt/dz exactly
                out[ok] = log_dt
            else:
                x = self.from_sampler(zk)
                log_dx = math.log(width) + log_dt + (np.log(x) if log_scale else 0.0)
                out[ok] = self.logpdf(x) + log_dx
        else:
            # d(shift + e^z)/dz = e^z, so log|dx/dz| = z. Overflowing e^z gives -inf density.
            out[ok] = self.logpdf(self.from_sampler(zk)) + zk
        return out

    def sample(self, rng: np.random.Generator, size: int | tuple[int, ...]) -> np.ndarray:
        """Draw from the prior in natural units.

        Parameters
        ----------
        rng : numpy.random.Generator
            The random source.
        size : int or tuple of int
            Output shape.
        """
        p = self.params
        if self.kind == "uniform":
            return rng.uniform(p["low"], p["high"], size)
        if self.kind == "loguniform":
            return np.exp(rng.uniform(math.log(p["low"]), math.log(p["high"]), size))
        if self.kind == "normal":
            return rng.normal(p["mu"], p["sigma"], size)
        if self.kind == "halfnormal":
            return np.abs(rng.normal(0.0, p["sigma"], size))
        if self.kind == "exponential":
            return p["low"] + rng.exponential(p["mu"], size)
        if self.kind == "rw2":
            raise ValueError("an rw2 prior is joint: draw it with PriorSet.sample")
        return self._sample_truncnormal(rng, size)

    def _sample_truncnormal(
        self, rng: np.random.Generator, size: int | tuple[int, ...]
    ) -> np.ndarray:
        """Inverse-CDF sampling, reflected into the lower tail where that is more precise."""
        from scipy.special import ndtr, ndtri

        p = self.params
        a = (p["low"] - p["mu"]) / p["sigma"]
        b = (p["high"] - p["mu"]) / p["sigma"]
        sign = 1.0
        if a > 0:
            a, b, sign = -b, -a, -1.0
        u = rng.uniform(ndtr(a), ndtr(b), size)
        t = np.clip(ndtri(u), a, b)
        return np.clip(p["mu"] + sign * p["sigma"] * t, p["low"], p["high"])

    def to_dict(self) -> dict:
        """``{"kind": ..., <params>..., "coordinate": ...}`` for provenance (JSON-ready)."""
        return {"kind": self.kind, **self.params, "coordinate": self.coordinate}


class PriorSet:
    """Priors of an ordered list of parameters, and the sampler's coordinates.

    Parameters
    ----------
    names : sequence of str
        Parameter order (the last axis of every array below).
    priors : mapping of str to Prior
        Exactly one prior per name.

    Examples
    --------
    >>> ps = default_priors(["alpha", "F0_R"])
    >>> z = ps.to_unconstrained(np.array([0.1, 0.5]))
    >>> ps.from_unconstrained(z)
    array([0.1, 0.5])
    """

    def __init__(self, names: Sequence[str], priors: Mapping[str, Prior]) -> None:
        names = tuple(names)
        if len(set(names)) != len(names):
            raise ValueError(f"duplicate parameter names in {names}")
        missing = [n for n in names if n not in priors]
        extra = sorted(set(priors) - set(names))
        if missing or extra:
            raise ValueError(f"priors do not match names: missing {missing}, extra {extra}")
        self.names: tuple[str, ...] = names
        self.priors: dict[str, Prior] = {n: priors[n] for n in names}
        self._rw2 = self._rw2_block()

    def _rw2_block(self) -> tuple[np.ndarray, int, float, float] | None:
        """``(coefficient columns in k order, ndf_tau column, slope_mu, slope_sigma)``."""
        cols = [i for i, n in enumerate(self.names) if self.priors[n].kind == "rw2"]
        if not cols:
            return None
        ks = [int(self.names[i][len("ndf_c") :]) for i in cols]
        order = np.argsort(ks)
        if sorted(ks) != list(range(1, len(ks) + 1)) or "ndf_tau" not in self.names:
            raise ValueError("rw2 priors need ndf_c1 ... ndf_cM and ndf_tau")
        p = self.priors[self.names[cols[0]]].params
        return (
            np.asarray(cols)[order],
            self.names.index("ndf_tau"),
            p["slope_mu"],
            p["slope_sigma"],
        )

    def rw2_log_density(self, x: np.ndarray) -> np.ndarray:
        """The joint ``rw2`` term at natural values x (..., P): 0 without a tabulated NDF.

        ``Σ_k log N(c_k − 2 c_{k−1} + c_{k−2}; 0, τ²) + log N(c_1 − c_0; slope_mu,
        slope_sigma²)`` with ``c_0 = 0`` and τ = ``ndf_tau``; ``-inf`` for τ <= 0 or
        non-finite input, never NaN.
        """
        x = self._last_axis(x, "x")
        if self._rw2 is None:
            return np.zeros(x.shape[:-1])
        cols, tau_col, mu, sd = self._rw2
        c = np.concatenate([np.zeros(x.shape[:-1] + (1,)), x[..., cols]], axis=-1)
        tau = x[..., tau_col]
        ok = np.all(np.isfinite(c), axis=-1) & np.isfinite(tau) & (tau > 0.0)
        tau_s = np.where(ok, tau, 1.0)
        c = np.where(ok[..., None], c, 0.0)
        d2 = np.diff(c, 2, axis=-1)
        with np.errstate(over="ignore"):
            lp = -0.5 * np.sum((d2 / tau_s[..., None]) ** 2, axis=-1)
        lp = lp - d2.shape[-1] * (np.log(tau_s) + _LOG_SQRT_2PI)
        lp = lp - 0.5 * ((c[..., 1] - mu) / sd) ** 2 - math.log(sd) - _LOG_SQRT_2PI
        return np.where(ok & ~np.isnan(lp), lp, -np.inf)

    def __len__(self) -> int:
        return len(self.names)

    def __getitem__(self, name: str) -> Prior:
        return self.priors[name]

    def __repr__(self) -> str:
        inner = ", ".join(f"{n}={p.kind}{p.params}" for n, p in self.priors.items())
        return f"PriorSet({inner})"

    def _last_axis(self, a: np.ndarray, what: str) -> np.ndarray:
        a = np.asarray(a, dtype=float)
        if a.ndim == 0 or a.shape[-1] != len(self.names):
            raise ValueError(f"{what} must have {len(self.names)} values on its last axis")
        return a

    def replace(self, overrides: Mapping[str, Prior]) -> "PriorSet":
        """A copy with some priors replaced (names must already be in the set)."""
        unknown = sorted(set(overrides) - set(self.names))
        if unknown:
            raise ValueError(f"unknown parameters {unknown}")
        return PriorSet(self.names, {**self.priors, **overrides})

    def sampler_bounds(self) -> np.ndarray:
        """Support of each parameter in sampling coordinates, shape (P, 2)."""
        return np.array([self.priors[n].sampler_bounds() for n in self.names], dtype=float)

    def logit_columns(self) -> np.ndarray:
        """(P,) bool: the parameters sampled in logit coordinates (for the MAP search)."""
        return np.array([self.priors[n].coordinate == "logit" for n in self.names])

    def to_unconstrained(self, x: np.ndarray) -> np.ndarray:
        """Natural values (..., P) -> sampling coordinates (..., P).

        Raises
        ------
        BadInput
            If a value is not finite or lies outside its prior's support (where its prior
            density is zero: no sampler may start there).
        """
        x = self._last_axis(x, "x")
        z = np.empty_like(x)
        for i, name in enumerate(self.names):
            prior = self.priors[name]
            xi = x[..., i]
            low, high = prior.support
            bad = ~(np.isfinite(xi) & (xi >= low) & (xi <= high))
            if prior.coordinate == "log":
                bad |= xi <= prior.shift
            if bad.any():
                value = xi[bad].flat[0]
                raise BadInput(
                    f"parameter {name!r} = {value} is outside its {prior.kind} prior's "
                    f"support [{low}, {high}]; choose a start or value inside it"
                )
            z[..., i] = prior.to_sampler(xi)
        return z

    def from_unconstrained(self, z: np.ndarray) -> np.ndarray:
        """Sampling coordinates (..., P) -> natural values (..., P)."""
        z = self._last_axis(z, "z")
        x = np.empty_like(z)
        for i, name in enumerate(self.names):
            x[..., i] = self.priors[name].from_sampler(z[..., i])
        return x

    def log_prior(self, z: np.ndarray) -> np.ndarray:
        """Log prior density of sampling coordinates, Jacobian included.

        Parameters
        ----------
        z : numpy.ndarray, shape (..., P)
            Points in sampling coordinates, e.g. (W, P) for W walkers.

        Returns
        -------
        numpy.ndarray, shape (...)
            ``-inf`` where any parameter is outside its support or not finite; never NaN.
        """
        z = self._last_axis(z, "z")
        total = np.zeros(z.shape[:-1])
        for i, name in enumerate(self.names):
            total += self.priors[name].logpdf_sampler(z[..., i])
        if self._rw2 is not None:  # identity coordinates: no Jacobian
            with np.errstate(invalid="ignore"):
                total = total + self.rw2_log_density(self.from_unconstrained(z))
            total = np.where(np.isnan(total), -np.inf, total)
        return total

    def sample(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """``n`` prior draws in natural units, shape (n, P) (the ``rw2`` block jointly)."""
        cols = [
            np.zeros(n) if self.priors[name].kind == "rw2" else self.priors[name].sample(rng, n)
            for name in self.names
        ]
        x = np.stack(cols, axis=-1)
        if self._rw2 is not None:
            idx, tau_col, mu, sd = self._rw2
            tau = x[:, tau_col]
            c_prev, c = np.zeros(n), rng.normal(mu, sd, n)
            x[:, idx[0]] = c
            for i in idx[1:]:
                c_prev, c = c, 2.0 * c - c_prev + tau * rng.standard_normal(n)
                x[:, i] = c
        return x

    def to_dict(self) -> dict[str, dict]:
        """``{name: prior.to_dict()}`` in parameter order, for provenance."""
        return {n: p.to_dict() for n, p in self.priors.items()}


def _check_names(names: Sequence[str], where: str) -> tuple[str, ...]:
    names = tuple(names)
    unknown = [n for n in names if _base_of(n) is None]
    if unknown:
        raise BadInput(
            f"{where}: unknown parameter {unknown[0]!r}; valid names: {', '.join(PARAMETER_NAMES)}"
        )
    return names


def _check_domain(name: str, prior: Prior, rayleigh_rice: bool) -> None:
    """Refuse a prior that puts mass outside the parameter's physical domain."""
    base = _base_of(name) or name
    low, inclusive, high = _DOMAIN[base]
    if rayleigh_rice and base == "psd_c":
        low, inclusive = 1.0, False
    p_low, p_high = prior.support
    # A log coordinate never reaches its shift, so a support starting there is open.
    reaches_low = not (prior.coordinate == "log" and p_low == prior.shift)
    if p_low < low or (p_low == low and not inclusive and reaches_low):
        op = ">=" if inclusive else ">"
        raise BadInput(
            f"a {prior.kind} prior on {name} allows values down to {p_low}, but {name} needs "
            f"{op} {low}{' (rayleigh-rice)' if rayleigh_rice and base == 'psd_c' else ''}; "
            f"raise low or use a kind bounded there"
        )
    if p_high > high:
        raise BadInput(
            f"a {prior.kind} prior on {name} allows values up to {p_high}, but {name} needs "
            f"<= {high}; lower high"
        )


def default_priors(
    names: Sequence[str],
    *,
    rayleigh_rice: bool = False,
    ndf_prior_scale: float = NDF_PRIOR_SCALE,
) -> PriorSet:
    """The default prior of every named parameter (module docstring; DESIGN §6).

    Parameters
    ----------
    names : sequence of str
        Parameter names of DESIGN §2.6 (plus ``sigma0`` and ``nu``), in sampling order.
    rayleigh_rice : bool, default False
        Use c uniform [1.05, 10] for ``psd_c`` (the Rayleigh-Rice form needs c > 1).
    ndf_prior_scale : float
        The half-normal scale of ``ndf_tau`` (``ModelSpec.ndf_prior_scale``).

    Raises
    ------
    BadInput
        For a name that is not a known parameter (the message lists the valid ones).
    """
    names = _check_names(names, "default priors")
    priors = {}
    for name in names:
        base = _base_of(name) or name  # _check_names refused unknown names
        kind, params = _DEFAULTS[base]
        if rayleigh_rice and base == "psd_c":
            kind, params = _RAYLEIGH_RICE_C
        if base == "ndf_tau":
            params = {"sigma": ndf_prior_scale}
        priors[name] = Prior(kind, dict(params))
    return PriorSet(names, priors)


def load_priors(
    path: str | Path,
    names: Sequence[str],
    *,
    rayleigh_rice: bool = False,
    ndf_prior_scale: float = NDF_PRIOR_SCALE,
) -> PriorSet:
    """Default priors for ``names``, overridden by the ``[priors.NAME]`` tables of a TOML file.

    Parameters
    ----------
    path : str or pathlib.Path
        A TOML file with only ``[priors.NAME]`` tables, each with ``kind`` and its keys.
    names : sequence of str
        The model's sampled parameters; the file may override any subset of them.
    ndf_prior_scale : float
        As in :func:`default_priors`.
    rayleigh_rice : bool, default False
        As in :func:`default_priors`; also requires an overriding ``psd_c`` prior to keep c > 1.

    Returns
    -------
    PriorSet

    Raises
    ------
    BadInput
        One line naming the file (and table) for an unreadable or invalid TOML file, a
        parameter not in ``names`` (valid ones listed), an unknown kind, missing, unexpected
        or non-numeric keys, improper bounds, or a prior outside the parameter's domain.
    """
    path = Path(path)
    where = f"priors file {path}"
    defaults = default_priors(names, rayleigh_rice=rayleigh_rice, ndf_prior_scale=ndf_prior_scale)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise BadInput(f"{where} does not exist; give the path of a TOML file") from None
    except UnicodeDecodeError:
        raise BadInput(f"{where} is not UTF-8 text; write it as a TOML file") from None
    except OSError as e:
        raise BadInput(f"cannot read {where}: {e.strerror or e}") from None
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        msg = " ".join(str(e).split())
        raise BadInput(f"{where} is not valid TOML: {msg}") from None

    example = '[priors.alpha] with kind = "loguniform", low = 1e-4, high = 1'
    other = sorted(set(doc) - {"priors"})
    if other:
        raise BadInput(
            f"{where}: unknown top-level key {other[0]!r}; expected tables like {example}"
        )
    table = doc.get("priors", {})
    if not isinstance(table, dict):
        raise BadInput(f"{where}: 'priors' must be a table of tables like {example}")
    overrides: dict[str, Prior] = {}
    for name, spec in table.items():
        here = f"{where}, [priors.{name}]"
        if name not in defaults.names:
            hint = " (it is not sampled in this model)" if _base_of(name) else ""
            raise BadInput(
                f"{here}: unknown parameter {name!r}{hint}; valid for this model: "
                f"{', '.join(defaults.names)}"
            )
        if _base_of(name) == "ndf_c":
            raise BadInput(
                f"{here}: the spline coefficients have one joint smoothness prior; set its "
                "scale with [priors.ndf_tau] or --ndf-prior-scale instead"
            )
        if not isinstance(spec, dict):
            raise BadInput(f"{here}: must be a table with kind and its keys, like {example}")
        params = dict(spec)
        kind = params.pop("kind", None)
        if kind is None:
            raise BadInput(f"{here}: missing 'kind'; one of {', '.join(KINDS)}")
        if not isinstance(kind, str) or kind not in KINDS:
            raise BadInput(f"{here}: unknown kind {kind!r}; valid kinds: {', '.join(KINDS)}")
        try:
            prior = Prior(kind, params)
            _check_domain(name, prior, rayleigh_rice)
        except BadInput as e:
            raise BadInput(f"{here}: {e}") from None
        overrides[name] = prior
    return defaults.replace(overrides)
