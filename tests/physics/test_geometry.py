"""Half/difference angles and the MERL grid maps (DESIGN §1.1-§1.2) against independent forms."""

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from bayesbrdf.physics import geometry

HALF_PI = math.pi / 2
angle = st.floats(0.0, HALF_PI, allow_nan=False)
azimuth = st.floats(0.0, 2 * math.pi, allow_nan=False, exclude_max=True)


def _vec(theta, phi):
    return np.array(
        [math.sin(theta) * math.cos(phi), math.sin(theta) * math.sin(phi), math.cos(theta)]
    )


@settings(max_examples=300, deadline=None)
@given(theta_h=angle, theta_d=angle, phi_d=azimuth, phi_h=azimuth)
def test_closed_forms_against_vector_construction(theta_h, theta_d, phi_d, phi_h):
    wi, wo = geometry.half_diff_to_io(theta_h, theta_d, phi_d, phi_h)
    assert abs(np.linalg.norm(wi) - 1) < 1e-12
    assert abs(np.linalg.norm(wo) - 1) < 1e-12
    a = math.cos(theta_h) * math.cos(theta_d)
    b = math.sin(theta_h) * math.sin(theta_d) * math.cos(phi_d)
    assert abs(wi[2] - (a - b)) < 1e-12  # cos θi
    assert abs(wo[2] - (a + b)) < 1e-12  # cos θo
    h = _vec(theta_h, phi_h)
    assert abs(wi @ h - math.cos(theta_d)) < 1e-12
    assert abs(wo @ h - math.cos(theta_d)) < 1e-12
    s = wi + wo
    assert abs(math.hypot(s[0], s[1]) - 2 * math.sin(theta_h) * math.cos(theta_d)) < 1e-12
    cos_i, cos_o = geometry.cos_theta_io(theta_h, theta_d, phi_d)
    assert abs(cos_i - wi[2]) < 1e-12 and abs(cos_o - wo[2]) < 1e-12


@settings(max_examples=300, deadline=None)
@given(
    theta_h=st.floats(1e-3, HALF_PI - 1e-3),
    theta_d=st.floats(1e-3, HALF_PI - 1e-3),
    phi_d=azimuth,
    phi_h=azimuth,
)
def test_inverse_recovers_angles(theta_h, theta_d, phi_d, phi_h):
    wi, wo = geometry.half_diff_to_io(theta_h, theta_d, phi_d, phi_h)
    th, ph, td, pd = geometry.io_to_half_diff(wi, wo)
    assert abs(th - theta_h) < 1e-7 and abs(td - theta_d) < 1e-7
    # compare azimuths on the circle
    assert abs(math.cos(pd) - math.cos(phi_d)) < 1e-7 and abs(math.sin(pd) - math.sin(phi_d)) < 1e-7
    assert abs(math.cos(ph) - math.cos(phi_h)) < 1e-7 and abs(math.sin(ph) - math.sin(phi_h)) < 1e-7
    assert -math.pi <= pd < math.pi


@settings(max_examples=300, deadline=None)
@given(
    theta_i=st.floats(0.0, HALF_PI),
    phi_i=azimuth,
    theta_o=st.floats(0.0, HALF_PI),
    phi_o=azimuth,
)
def test_io_to_half_diff_against_rotation_matrices(theta_i, phi_i, theta_o, phi_o):
    wi, wo = _vec(theta_i, phi_i), _vec(theta_o, phi_o)
    s = wi + wo
    if np.linalg.norm(s) < 1e-6:  # opposite directions: h undefined
        return
    h = s / np.linalg.norm(s)
    theta_h = math.acos(min(1.0, h[2]))
    phi_h = math.atan2(h[1], h[0])
    cz, sz = math.cos(-phi_h), math.sin(-phi_h)
    rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    cy, sy = math.cos(-theta_h), math.sin(-theta_h)
    ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    d = ry @ rz @ wi
    th, _, td, pd = geometry.io_to_half_diff(wi, wo)
    assert abs(th - theta_h) < 1e-9
    assert abs(math.cos(td) - d[2]) < 1e-9
    if math.hypot(d[0], d[1]) > 1e-6:
        assert abs(math.cos(pd) - d[0] / math.hypot(d[0], d[1])) < 1e-6
    # i·h = o·h = cos θd for any pair of directions
    assert abs(wi @ h - math.cos(td)) < 1e-9 and abs(wo @ h - math.cos(td)) < 1e-9


@settings(max_examples=300, deadline=None)
@given(theta_h=angle, theta_d=angle)
def test_above_horizon_for_every_phi_d_iff_sum_below_right_angle(theta_h, theta_d):
    if abs(theta_h + theta_d - HALF_PI) < 1e-9:
        return
    phi = np.linspace(0.0, 2 * math.pi, 721)  # includes φd = 0 and π, the extremes
    always = bool(np.all(geometry.both_above_horizon(theta_h, theta_d, phi)))
    assert always == (theta_h + theta_d < HALF_PI)


@settings(max_examples=200, deadline=None)
@given(theta_h=angle, theta_d=angle, phi_d=azimuth)
def test_both_above_horizon_matches_vectors(theta_h, theta_d, phi_d):
    wi, wo = geometry.half_diff_to_io(theta_h, theta_d, phi_d)
    if min(abs(wi[2]), abs(wo[2])) < 1e-12:
        return
    assert bool(geometry.both_above_horizon(theta_h, theta_d, phi_d)) == (wi[2] > 0 and wo[2] > 0)


def test_bin_angles_formulas():
    for convention, off in (("centre", 0.5), ("lower", 0.0)):
        th, td, pd = geometry.bin_angles(convention)
        assert th.shape == (90,) and td.shape == (90,) and pd.shape == (180,)
        for i in (0, 1, 44, 89):
            assert math.isclose(th[i], HALF_PI * ((i + off) / 90) ** 2, rel_tol=1e-15)
            assert math.isclose(td[i], math.radians(i + off), rel_tol=1e-15, abs_tol=1e-300)
        for k in (0, 90, 179):
            assert math.isclose(pd[k], math.radians(k + off), rel_tol=1e-15, abs_tol=1e-300)
    lower, _, _ = geometry.bin_angles("lower")
    # θh bin widths grow from 0.011° (i = 0) to 1.99° (i = 89) (DESIGN §1.1)
    assert abs(math.degrees(lower[1] - lower[0]) - 0.0111) < 1e-4
    assert abs(90.0 - math.degrees(lower[89]) - 1.9889) < 1e-4


def test_centre_angles_through_floor_give_their_index():
    th, td, pd = geometry.bin_angles("centre")
    np.testing.assert_array_equal(geometry.theta_h_index(th), np.arange(90))
    np.testing.assert_array_equal(geometry.theta_d_index(td), np.arange(90))
    np.testing.assert_array_equal(geometry.phi_d_index(pd), np.arange(180))


def test_rounding_trap_of_lower_edges():
    """Lower-edge angles through floor give i - 1 for some bins (never anything else)."""
    th, td, pd = geometry.bin_angles("lower")
    n_wrong = 0
    for angles, index_of, n in (
        (th, geometry.theta_h_index, 90),
        (td, geometry.theta_d_index, 90),
        (pd, geometry.phi_d_index, 180),
        # the same edges computed the other natural way, in degrees
        (np.radians(np.arange(90.0)), geometry.theta_d_index, 90),
        (np.radians(np.arange(180.0)), geometry.phi_d_index, 180),
    ):
        i = np.arange(n)
        got = index_of(angles)
        wrong = got != i
        assert np.all(got[wrong] == i[wrong] - 1)
        n_wrong += int(wrong.sum())
    assert n_wrong > 0  # the trap is real: indexing arrays directly is the only safe way
    # indexing the arrays directly is exact: a bin's angle is the formula at that index
    i = np.arange(90)
    np.testing.assert_array_equal(th[i], HALF_PI * (i / 90.0) ** 2)


@settings(max_examples=300, deadline=None)
@given(i=st.integers(0, 89), k=st.integers(0, 179), t=st.floats(1e-6, 1 - 1e-6))
def test_angle_inside_a_bin_maps_to_it(i, k, t):
    lo_h, hi_h = HALF_PI * (i / 90) ** 2, HALF_PI * ((i + 1) / 90) ** 2
    assert int(geometry.theta_h_index(lo_h + t * (hi_h - lo_h))) == i
    assert int(geometry.theta_d_index((i + t) * HALF_PI / 90)) == i
    assert int(geometry.phi_d_index((k + t) * math.pi / 180)) == k
    # negative φd is reflected by +π (reciprocity)
    assert int(geometry.phi_d_index((k + t) * math.pi / 180 - math.pi)) == k


def test_index_clamping():
    assert int(geometry.theta_h_index(-0.1)) == 0
    assert int(geometry.theta_h_index(2.0)) == 89
    assert int(geometry.theta_d_index(HALF_PI)) == 89
    assert int(geometry.phi_d_index(math.pi)) == 179


def test_merl_indices_of_bin_centres_and_reciprocity():
    rng = np.random.default_rng(3)
    i = rng.integers(0, 90, 5000)
    j = rng.integers(0, 90, 5000)
    k = rng.integers(0, 180, 5000)
    th, td, pd = geometry.bin_angles("centre")
    wi, wo = geometry.half_diff_to_io(th[i], td[j], pd[k], rng.uniform(0, 2 * np.pi, 5000))
    for a, b in ((wi, wo), (wo, wi)):  # swapping in and out: φd -> φd + π, same bin
        gi, gj, gk = geometry.merl_indices(a, b)
        np.testing.assert_array_equal(gi, i)
        np.testing.assert_array_equal(gj, j)
        np.testing.assert_array_equal(gk, k)
