"""Sphere geometry, tangent frames, MERL lookup and tone mapping of bayesbrdf.evaluation.render."""

import numpy as np
import pytest

from bayesbrdf.core.errors import BadInput
from bayesbrdf.evaluation.render import (
    check_lights,
    light_direction,
    local_directions,
    lookup_measured,
    render_spheres,
    sphere_normals,
    srgb_encode,
    tangent_frame,
    tonemap,
)
from bayesbrdf.io.sources import open_source
from bayesbrdf.io.synthetic import spec_from_truth
from bayesbrdf.physics.geometry import io_to_half_diff, merl_indices


@pytest.fixture(scope="module")
def noiseless():
    table = open_source("synthetic:metal-no-diffraction", synthetic_noise=0.0)
    truth = table.provenance["truth"]
    spec = spec_from_truth(truth)
    return table, spec, np.array([truth["parameters"][n] for n in spec.parameter_names])


def test_sphere_normals_are_unit_and_image_y_points_up():
    n, inside = sphere_normals(32)
    assert n.shape == (32, 32, 3) and inside.shape == (32, 32)
    np.testing.assert_allclose(np.linalg.norm(n[inside], axis=-1), 1.0)
    assert np.all(n[inside][:, 2] > 0)
    assert not inside[0, 0] and inside[16, 16]
    assert n[1, 16, 1] > 0.9  # top row: y = +1
    assert n[16, 30, 0] > 0.9  # right column: x = +1
    assert 0.75 < inside.mean() < 0.8  # π/4 of the square


def test_tangent_frames_are_orthonormal_and_right_handed():
    rng = np.random.default_rng(0)
    v = rng.standard_normal((2000, 3))
    v[:, 2] = np.abs(v[:, 2])
    v[:5] = [[0, 0, 1], [1e-9, 0, 1], [1, 0, 1e-12], [0, 1, 1e-6], [0.6, 0.8, 0]]
    n = v / np.linalg.norm(v, axis=-1, keepdims=True)
    t, b = tangent_frame(n)
    for a, c in ((t, t), (b, b), (n, n)):
        np.testing.assert_allclose(np.sum(a * c, axis=-1), 1.0, atol=1e-12)
    for a, c in ((t, b), (t, n), (b, n)):
        np.testing.assert_allclose(np.sum(a * c, axis=-1), 0.0, atol=1e-12)
    np.testing.assert_allclose(np.cross(t, b), n, atol=1e-12)


def test_local_directions_keep_the_cosines_and_any_tangent_gives_the_same_angles():
    n, inside = sphere_normals(24)
    n = n[inside]
    light = light_direction(40.0, 30.0)
    wi, wo = local_directions(n, light)
    np.testing.assert_allclose(wi[:, 2], n @ light, atol=1e-12)
    np.testing.assert_allclose(wo[:, 2], n[:, 2], atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(wi, axis=-1), 1.0)
    np.testing.assert_allclose(np.sum(wi * wo, axis=-1), light[2], atol=1e-12)  # l·v
    # rotate every tangent frame about its normal: the isotropic angles do not change
    a = 0.7
    rot = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    th, _, td, pd = io_to_half_diff(wi, wo)
    th2, _, td2, pd2 = io_to_half_diff(wi @ rot.T, wo @ rot.T)
    np.testing.assert_allclose(th2, th, atol=1e-9)
    np.testing.assert_allclose(td2, td, atol=1e-9)
    np.testing.assert_allclose(np.cos(pd2), np.cos(pd), atol=1e-9)


def test_light_direction_convention():
    np.testing.assert_allclose(light_direction(0, 123), [0, 0, 1], atol=1e-15)
    np.testing.assert_allclose(light_direction(90, 0), [1, 0, 0], atol=1e-15)
    np.testing.assert_allclose(light_direction(90, 90), [0, 1, 0], atol=1e-15)


@pytest.mark.parametrize("bad", [[], [(90.0, 0.0)], [(-1.0, 0.0)], [(np.nan, 0.0)], [(45.0,)]])
def test_bad_lights(bad):
    with pytest.raises(BadInput):
        check_lights(bad)


def test_srgb_curve():
    assert srgb_encode(np.array(0.0)) == 0.0
    assert srgb_encode(np.array(1.0)) == pytest.approx(1.0)
    assert srgb_encode(np.array(0.5)) == pytest.approx(0.735357, abs=1e-6)
    x = 0.0031308
    assert srgb_encode(np.array(x)) == pytest.approx(12.92 * x, rel=1e-4)  # continuous
    np.testing.assert_array_equal(tonemap(np.array([-1.0, 5.0]), 1.0), [0.0, 1.0])


def test_lookup_is_merls(noiseless):
    table = noiseless[0]
    n, inside = sphere_normals(16)
    wi, wo = local_directions(n[inside], light_direction(45, 0))
    rho, valid = lookup_measured(table, wi, wo)
    ih, id_, ip = merl_indices(wi, wo)
    np.testing.assert_array_equal(rho, np.where(valid, table.values[ih, id_, ip], 0.0))
    np.testing.assert_array_equal(valid, table.mask[ih, id_, ip])


def test_generating_model_matches_the_measured_sphere(noiseless):
    table, spec, theta = noiseless
    r = render_spheres(table, spec, theta, lights=[(45.0, 0.0), (20.0, 90.0)], size=48)
    assert r.measured.shape == r.model.shape == (2, 48, 48, 3)
    assert r.sd is None and r.panels == ("measured", "model")
    assert np.median(r.relative_difference()) < 0.02
    # unlit and background pixels stay black; lit ones are the only evaluated ones
    assert np.all(r.model[~r.lit] == 0) and np.all(r.model[r.lit].sum(axis=-1) > 0)
    # the highlight sits at the half vector: x = sin(θ/2) toward the light
    lum = r.model[0].sum(axis=-1)
    iy, ix = np.unravel_index(np.argmax(lum), lum.shape)
    c = (np.arange(48) + 0.5) / 48 * 2 - 1
    assert c[ix] == pytest.approx(np.sin(np.radians(22.5)), abs=0.05)
    assert -c[iy] == pytest.approx(0.0, abs=0.05)
    lum = r.model[1].sum(axis=-1)
    iy, ix = np.unravel_index(np.argmax(lum), lum.shape)
    assert -c[iy] == pytest.approx(np.sin(np.radians(10.0)), abs=0.05) and abs(c[ix]) < 0.05
    # one exposure for both spheres: the measured 99th percentile maps to 1
    p99 = np.percentile(r.measured[r.measured_valid], 99.0)
    assert r.exposure == pytest.approx(1.0 / p99)
    comp = r.composite()
    assert comp.shape == (96, 96, 3) and comp.dtype == np.uint8


def test_draws_give_an_sd_image(noiseless):
    table, spec, theta = noiseless
    rng = np.random.default_rng(1)
    draws = theta * (1.0 + 0.01 * rng.standard_normal((8, theta.size)))
    r = render_spheres(table, spec, theta, draws=draws, size=16)
    assert r.panels == ("measured", "model", "sd") and r.n_draws == 8
    assert np.all(r.sd[r.lit].sum(axis=-1) > 0) and np.all(r.sd[~r.lit] == 0)
    assert r.composite().shape == (16, 48, 3)
    assert r.summary()["sd_gain"] > 1.0


@pytest.mark.parametrize("size", [4, 4096, 10.5])
def test_bad_size(noiseless, size):
    table, spec, theta = noiseless
    with pytest.raises(BadInput, match="size"):
        render_spheres(table, spec, theta, size=size)


def test_bad_parameters(noiseless):
    table, spec, theta = noiseless
    with pytest.raises(BadInput):
        render_spheres(table, spec, theta[:-1], size=16)
    bad = theta.copy()
    bad[spec.parameter_names.index("alpha")] = -1.0
    with pytest.raises(BadInput, match="alpha"):
        render_spheres(table, spec, bad, size=16)
