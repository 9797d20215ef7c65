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


# ---- quadrature:N: per-channel Gauss rules of the 1 nm channel weights ------------------------

QUADRATURE_NS = [1, 2, 3, 4, 5, 6]


def _legendre(k, lam_um):
    """Legendre polynomial P_k on 380-780 nm: a well-conditioned basis of degree k in λ."""
    return np.polynomial.legendre.Legendre.basis(k)((np.asarray(lam_um) - 0.58) / 0.2)


@pytest.mark.parametrize("n", QUADRATURE_NS)
def test_quadrature_rule_is_the_gauss_rule_of_each_channel_weight(n):
    from bayesbrdf.bench.exact import fine_band_weights

    lam, fine = fine_band_weights()  # the 1 nm reference (colour-science)
    nodes, weights = spectral.quadrature_rule(n)
    assert nodes.shape == weights.shape == (3, n)
    assert np.all(weights > 0.0)
    np.testing.assert_allclose(weights.sum(axis=1), 1.0, rtol=1e-12)
    assert np.all(np.diff(nodes, axis=1) > 0.0)
    assert np.all((nodes > 0.38) & (nodes < 0.78))
    with pytest.raises(ValueError):
        nodes[0, 0] = 0.5  # read-only
    for c in range(3):
        # Every polynomial of degree <= 2n - 1 in λ is integrated exactly against w_c ...
        for k in range(2 * n):
            exact = fine[c] @ _legendre(k, lam)
            assert weights[c] @ _legendre(k, nodes[c]) == pytest.approx(exact, abs=1e-11), k
        # ... and degree 2n is not: the squared node polynomial vanishes at the nodes.
        node_poly = np.prod([(lam - x) / 0.2 for x in nodes[c]], axis=0) ** 2
        assert fine[c] @ node_poly > 1e-8


@pytest.mark.parametrize("n", [1, 3, 6])
def test_quadrature_nodes_are_the_channel_rules_in_one_block_matrix(n):
    wl, w = spectral.spectral_nodes(f"quadrature:{n}")
    nodes, weights = spectral.quadrature_rule(n)
    assert wl.shape == (3 * n,) and w.shape == (3, 3 * n)
    for c in range(3):
        block = slice(c * n, (c + 1) * n)
        np.testing.assert_array_equal(wl[block], nodes[c])
        np.testing.assert_array_equal(w[c, block], weights[c])
        assert np.count_nonzero(w[c]) == n  # zero at the other channels' nodes
    # A Gauss rule integrates λ exactly: the centroids are the band tables' (hat weights are
    # exact for λ too).
    np.testing.assert_allclose(
        spectral.channel_centroids(f"quadrature:{n}"), spectral.band_centroids(81), atol=1e-9
    )


def test_unknown_quadrature_counts_are_refused():
    from bayesbrdf.core.errors import BadInput

    with pytest.raises(ValueError, match="available"):
        spectral.quadrature_rule(7)
    with pytest.raises(BadInput):
        spectral.spectral_nodes("quadrature:0")


@pytest.fixture(scope="module")
def lobe_grid():
    """The 2015 lobe over its prior box (DESIGN §6) at angles up to 89° (x in 0-2), with its
    1 nm reference (bench.exact.fine_diffraction)."""
    from bayesbrdf.bench.exact import fine_diffraction
    from bayesbrdf.physics.model import ModelSpec

    th, td = np.meshgrid(np.radians(np.linspace(0.0, 89.0, 30)), np.radians([0.0, 30, 60, 89]))
    spec = ModelSpec.parse("diffraction", fresnel="none")
    cases = []
    for b in np.geomspace(0.1, 20.0, 6):
        for c in (1.05, 2.0, 3.0, 4.5, 6.0):
            p = {"psd_A": 1.0, "psd_b": float(b), "psd_c": float(c)}
            cases.append((p, fine_diffraction(spec, p, th, td)))
    return cases, th, td


def _max_log_error(spectral_mode, lobe_grid):
    """Worst |log S_mode - log S_1nm| of the diffraction lobe (physics.lobes vs the 1 nm sum)."""
    from bayesbrdf.physics.lobes import evaluate_components
    from bayesbrdf.physics.model import ModelSpec

    cases, th, td = lobe_grid
    spec = ModelSpec.parse("diffraction", spectral=spectral_mode, fresnel="none")
    worst = 0.0
    for p, ref in cases:
        got = evaluate_components(spec, p, th, td, np.pi / 2)["diffraction"]
        above = got[..., 0] > 0.0  # lobes.py zeroes directions below the horizon
        assert above.mean() > 0.5
        worst = max(worst, float(np.max(np.abs(np.log(got[above]) - np.log(ref[above])))))
    return worst


def test_quadrature_diffraction_converges_to_the_1nm_reference(lobe_grid):
    errors = [_max_log_error(f"quadrature:{n}", lobe_grid) for n in QUADRATURE_NS]
    assert all(a > 10 * b for a, b in zip(errors[:-1], errors[1:], strict=True)), errors
    # The default candidate quadrature:3 (9 nodes) meets 1e-4 in log ρ over the whole box
    # (measured 1.9e-5) where bands:81 does not (3.5e-4) ...
    assert errors[2] < 1e-4 < _max_log_error("bands:81", lobe_grid)
    # ... and quadrature:2 (6 nodes) is already within bands:9's error.
    assert errors[1] < _max_log_error("bands:9", lobe_grid) / 5


def test_quadrature_of_the_rayleigh_rice_factor_converges():
    """The λ⁻⁴ factor of the Rayleigh-Rice lobe: 1e-4 in log from quadrature:4."""
    from bayesbrdf.bench.exact import fine_band_weights
    from bayesbrdf.physics.psd import psd_2015

    lam, fine = fine_band_weights()
    x = np.linspace(0.0, 2.0, 41)[:, None]
    worst = []
    for n in (3, 4):
        nodes, weights = spectral.quadrature_rule(n)
        err = 0.0
        for b in np.geomspace(0.1, 20.0, 6):
            for cc in (1.05, 3.0, 6.0):
                for c in range(3):
                    ref = (psd_2015(x / lam, 1.0, b, cc) / lam**4) @ fine[c]
                    got = (psd_2015(x / nodes[c], 1.0, b, cc) / nodes[c] ** 4) @ weights[c]
                    err = max(err, float(np.max(np.abs(np.log(got) - np.log(ref)))))
        worst.append(err)
    assert worst[1] < 1e-4 < worst[0]  # measured 9e-6 and 2.5e-4
