"""bayesbrdf: Bayesian inference for measured reflectance (BRDFs).

Scope: measured isotropic BRDFs on the MERL half-angle grid (90 x 90 x 180, three channels),
explained by a Cook-Torrance microfacet lobe and a diffraction lobe driven by a surface power
spectral density. The derivative test of Holzschuch & Pacanowski (2015) gives per-cell priors
of diffraction versus specular dominance; emcee samples posteriors over roughness, Fresnel and
PSD parameters; LOO model comparison answers whether the wavelength dependence of the PSD is
consistent across R, G and B.

Importing this package is light: numpy only. emcee, arviz, colour and matplotlib are imported
by the functions that need them.
"""

__version__ = "0.1.0"

__all__ = ["__version__"]
