"""Spectral tables: shape, sign, provenance (recomputed with colour-science) and presets."""

import subprocess
import sys

import numpy as np
import pytest

from bayesbrdf.physics import spectral


@pytest.mark.parametrize("n", [9, 41, 81])
def test_band_tables_shape_and_sign(n):
    wl, w = spectral.band_weights(n)
    np.testing.assert_allclose(wl, np.linspace(0.38, 0.78, n))
    assert w.shape == (3, n)
    assert np.all(w >= 0.0)
    np.testing.assert_allclose(w.sum(axis=1), 1.0, rtol=1e-8)
    cen = spectral.band_centroids(n)
    assert cen[0] > cen[1] > cen[2]
    assert np.all((cen > 0.38) & (cen < 0.78))
    with pytest.raises(ValueError):
        w[0, 0] = 1.0  # read-only


def test_centroids_do_not_depend_on_n():
    # Hat-function weights integrate λ exactly, so the centroid is the continuous one.
    np.testing.assert_allclose(spectral.band_centroids(9), spectral.band_centroids(81), atol=1e-8)


def _recompute_with_colour(n):
    """Camera × D65 on 1 nm, hat weights built by scattering each fine sample to its nodes."""
    import colour

    shape = colour.SpectralShape(380, 780, 1)
    cam = colour.MSDS_CAMERA_SENSITIVITIES["Nikon 5100 (NPL)"].copy().align(shape).values
    d65 = colour.SDS_ILLUMINANTS["D65"].copy().align(shape).values
    dens = np.clip(cam, 0.0, None) * d65[:, None]
    fine = np.arange(380, 781, 1.0)
    quad = np.full(fine.size, 1.0)
    quad[[0, -1]] = 0.5  # trapezoid weights, 1 nm
    step = 400.0 / (n - 1)
    pos = (fine - 380.0) / step
    lo = np.minimum(np.floor(pos).astype(int), n - 2)
    frac = pos - lo
    w = np.zeros((3, n))
    for c in range(3):
        np.add.at(w[c], lo, (1 - frac) * dens[:, c] * quad)
        np.add.at(w[c], lo + 1, frac * dens[:, c] * quad)
    return w / w.sum(axis=1, keepdims=True), fine, dens


@pytest.mark.parametrize("n", [9, 41, 81])
def test_band_tables_recomputed_with_colour(n):
    ref, fine, dens = _recompute_with_colour(n)
    _, w = spectral.band_weights(n)
    np.testing.assert_allclose(w, ref, rtol=1e-7, atol=1e-10)
    cen = (fine[:, None] * dens).sum(0) / dens.sum(0) / 1000.0
    np.testing.assert_allclose(spectral.band_centroids(n), cen, atol=2e-4)


def test_effective_presets_recomputed_with_colour():
    import colour

    shape = colour.SpectralShape(380, 780, 1)
    fine = np.arange(380, 781, 1.0)[:, None]
    xyz = colour.MSDS_CMFS["CIE 1931 2 Degree Standard Observer"].copy().align(shape).values
    rgb = colour.XYZ_to_RGB(xyz, "sRGB", apply_cctf_encoding=False)
    d65 = colour.SDS_ILLUMINANTS["D65"].copy().align(shape).values[:, None]
    cmf = (fine * np.abs(rgb)).sum(0) / np.abs(rgb).sum(0) / 1000.0
    pos = np.clip(rgb * d65, 0.0, None)
    weighted = (fine * pos).sum(0) / pos.sum(0) / 1000.0
    np.testing.assert_allclose(spectral.EFFECTIVE_WAVELENGTHS["srgb-cmf-centroid"], cmf, atol=1e-4)
    np.testing.assert_allclose(spectral.EFFECTIVE_WAVELENGTHS["d65-weighted"], weighted, atol=1e-4)
    # DESIGN §3's rounded values.
    np.testing.assert_allclose(cmf, [0.584, 0.538, 0.463], atol=1e-3)
    np.testing.assert_allclose(weighted, [0.600, 0.539, 0.453], atol=1e-3)
    assert spectral.EFFECTIVE_WAVELENGTHS["stiles-burch"] == (0.645, 0.526, 0.444)


def test_physics_does_not_import_colour():
    code = (
        "import sys, numpy as np; from bayesbrdf.physics import lobes, spectral; "
        "from bayesbrdf.physics.model import ModelSpec; "
        "spec = ModelSpec.parse('diffraction', spectral='bands:41'); "
        "lobes.evaluate(spec, {'psd_A': 1.0, 'psd_b': 1.0, 'psd_c': 2.0}, 0.1, 0.2, 0.3); "
        "bad = [m for m in ('colour', 'matplotlib', 'emcee', 'arviz') if m in sys.modules]; "
        "print(','.join(bad))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""
