"""The physics of the forward models (DESIGN §2, §3): pure numpy, vectorised.

Modules, from the bottom up:

- :mod:`bayesbrdf.physics.ndf`: GGX and Beckmann distributions, Smith masking;
- :mod:`bayesbrdf.physics.fresnel`: Schlick, dielectric and conductor Fresnel, metal n, k tables;
- :mod:`bayesbrdf.physics.psd`: K-correlation and Löw 2012 spectral densities;
- :mod:`bayesbrdf.physics.spectral`: effective wavelengths and band weight tables;
- :mod:`bayesbrdf.physics.lobes`: the reference evaluation of a whole model.

Nothing here imports colour-science: the spectral tables are package data written by
``scripts/make_spectral_tables.py``.
"""

__all__ = ["fresnel", "lobes", "ndf", "psd", "spectral"]
