"""bayesbrdf: Bayesian inference for measured reflectance (BRDFs).

Measured isotropic BRDFs on the MERL half-angle grid (90 x 90 x 180, three channels) are
explained by a Cook-Torrance microfacet lobe and a diffraction lobe driven by a surface power
spectral density. The derivative test of Holzschuch & Pacanowski (2015) gives per-cell priors
of diffraction versus specular dominance; emcee samples posteriors over roughness, Fresnel and
PSD parameters; PSIS-LOO model comparison answers whether the wavelength dependence of the PSD
is consistent across R, G and B.

Importing this package costs numpy only: the names below are resolved on first use (PEP 562),
and emcee, arviz, colour and matplotlib are imported by the functions that need them.

Examples
--------
>>> import bayesbrdf as bb
>>> table = bb.open_source("synthetic:metal-diffraction")
>>> run = bb.fit(table, "lambert+ggx+diffraction", quick=True)  # doctest: +SKIP
>>> fig = bb.plots.plot_trace(run)  # doctest: +SKIP
"""

import importlib

__version__ = "0.1.0"

#: Public name -> "module:attribute" (or "module" for a module).
_LAZY = {
    "open_source": "bayesbrdf.api:open_source",
    "fit": "bayesbrdf.api:fit",
    "Run": "bayesbrdf.api:Run",
    "read_run": "bayesbrdf.api:read_run",
    "summarize": "bayesbrdf.api:summarize",
    "derivative_test": "bayesbrdf.api:derivative_test",
    "wavelength_test": "bayesbrdf.api:wavelength_test",
    "evaluate": "bayesbrdf.api:evaluate",
    "render_spheres": "bayesbrdf.api:render_spheres",
    "get_data_home": "bayesbrdf.core.data:get_data_home",
    "FitOptions": "bayesbrdf.fitting:FitOptions",
    "ModelSpec": "bayesbrdf.physics.model:ModelSpec",
    "BRDFTable": "bayesbrdf.core.table:BRDFTable",
    "BadInput": "bayesbrdf.core.errors:BadInput",
    "plots": "bayesbrdf.plots",
}

__all__ = ["__version__", *_LAZY]


def __getattr__(name: str):
    target = _LAZY.get(name)
    if target is None:
        raise AttributeError(f"module 'bayesbrdf' has no attribute {name!r}")
    module, _, attr = target.partition(":")
    value = importlib.import_module(module)
    if attr:
        value = getattr(value, attr)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(__all__)
