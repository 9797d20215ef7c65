"""Published ABC (Löw 2012) and SGD (Bagher 2012) fits: the formulas, the tables, the scale.

The oracles are transcriptions by hand, in scalar ``math``, of dj_brdf's ``abc::eval`` and
``sgd::eval`` at in-plane configurations, where θh = |θi − θo|/2 and θd = (θi + θo)/2 follow
from the angles without any vector geometry.
"""

import math

import numpy as np
import pytest

from bayesbrdf.core.errors import BadInput
from bayesbrdf.physics.published import (
    ABCFit,
    SGDFit,
    abc_brdf,
    read_abc_table,
    read_sgd_table,
    sgd_brdf,
    unpolarized_fresnel,
)

# alum-bronze, as printed in dj_brdf.h (and in fits/abc_low2012_params.csv)
ABC = dict(kd=(0.024514, 0.022346, 0.01622), a=(51.714554, 37.932693, 27.373095),
           b=10482.133789, c=0.816737, ior=2.236525)  # fmt: skip
SGD_ALUM_BRONZE = {
    "rhoD": (0.0478786, 0.0313514, 0.0200638), "rhoS": (0.0364976, 0.664975, 0.268836),
    "alpha": (0.014832, 0.0300126, 0.0490339), "p": (0.459076, 0.450056, 0.529272),
    "f0": (6.05524, 0.235756, 0.580647), "f1": (5.05524, 0.182842, 0.476088),
    "kap": (46.3841, 24.5961, 14.8261), "lambda": (2.60672, 2.97371, 2.7827),
    "c": (1.12717e-07, 1.06401e-07, 5.27952e-08), "k": (47.783, 36.2767, 31.6066),
    "theta0": (0.205635, 0.066289, -0.0661091),
}  # fmt: skip
# black-obsidian: c = 1e38, a hard cut-off of G1 at theta0 = 1.198 rad (68.7 deg)
SGD_OBSIDIAN = {
    "rhoD": (0.00130399, 0.0011376, 0.00107233), "rhoS": (0.133029, 0.125362, 0.126188),
    "alpha": (0.000153649, 0.000148939, 0.000179285), "p": (0.186234, 0.227495, 0.25745),
    "f0": (2.42486e-12, 0.0174133, 0.091766), "f1": (-0.0800755, -0.048671, 0.0406445),
    "kap": (5668.57, 5617.79, 4522.84), "lambda": (13.7614, 8.59526, 6.44667),
    "c": (1e38, 1e38, 1e38), "k": (117.224, 120.912, 113.366),
    "theta0": (1.19829, 1.19885, 1.19248),
}  # fmt: skip


def in_plane(theta_i_deg: float, theta_o_deg: float):
    """Directions on either side of the normal in the x-z plane, and (θi, θo, θh, θd)."""
    ti, to = math.radians(theta_i_deg), math.radians(theta_o_deg)
    wi = np.array([math.sin(ti), 0.0, math.cos(ti)])
    wo = np.array([-math.sin(to), 0.0, math.cos(to)])
    return wi, wo, ti, to, abs(ti - to) / 2.0, (ti + to) / 2.0


def abc_by_hand(ti, to, th, td, kd, a, b, c, ior):
    n, cd = ior, math.cos(td)
    g = math.sqrt(n * n + cd * cd - 1.0)
    f = (
        0.5
        * (g - cd) ** 2
        / (g + cd) ** 2
        * (1 + (cd * (g + cd) - 1) ** 2 / (cd * (g - cd) + 1) ** 2)
    )
    shadow = min(1.0, 2 * math.cos(th) * math.cos(ti) / cd, 2 * math.cos(th) * math.cos(to) / cd)
    return [
        kd[ch] / math.pi
        + f * (a[ch] / (1 + b * (1 - math.cos(th))) ** c) * shadow
        / (math.pi * math.cos(ti) * math.cos(to))
        for ch in range(3)
    ]  # fmt: skip


def sgd_by_hand(ti, to, th, td, p):
    out = []
    for ch in range(3):
        q = {k: v[ch] for k, v in p.items()}
        tan2 = math.tan(th) ** 2
        x = q["alpha"] + tan2 / q["alpha"]
        d = q["kap"] * math.exp(-x) / (math.pi * x ** q["p"] * math.cos(th) ** 4)
        cd = math.cos(td)
        f = q["f0"] - cd * q["f1"] + (1 - cd) ** 5 * (1 - q["f0"])

        def g1(theta, q=q):
            t = max(0.0, theta - q["theta0"])
            if t == 0.0:
                return 1.0
            e = q["c"] * t ** q["k"]
            if e > 700:  # exp overflows; 1 + lambda (1 - huge) clamps to 0
                return 0.0
            return min(1.0, max(0.0, 1 + q["lambda"] * (1 - math.exp(e))))

        spec = q["rhoS"] * f * d * g1(ti) * g1(to) / (math.cos(ti) * math.cos(to))
        out.append((q["rhoD"] + spec) / math.pi)
    return out


@pytest.mark.parametrize("angles", [(30.0, 45.0), (10.0, 12.0), (60.0, 20.0)])
def test_abc_equals_dj_brdf_transcribed_by_hand(angles):
    wi, wo, ti, to, th, td = in_plane(*angles)
    expected = abc_by_hand(ti, to, th, td, **ABC)
    got = abc_brdf(wi, wo, **ABC)
    np.testing.assert_allclose(got, expected, rtol=1e-12)
    # reciprocity: swapping the directions changes nothing
    np.testing.assert_allclose(abc_brdf(wo, wi, **ABC), got, rtol=1e-12)


@pytest.mark.parametrize("angles", [(30.0, 45.0), (5.0, 6.0), (20.0, 75.0)])
def test_sgd_equals_dj_brdf_transcribed_by_hand(angles):
    wi, wo, ti, to, th, td = in_plane(*angles)
    for params in (SGD_ALUM_BRONZE, SGD_OBSIDIAN):
        np.testing.assert_allclose(
            sgd_brdf(wi, wo, params), sgd_by_hand(ti, to, th, td, params), rtol=1e-12
        )


def test_sgd_cut_off_is_exact_and_quiet():
    # beyond theta0 the c = 1e38 mask is 0: only the diffuse term is left, with no warning
    wi, wo, *_ = in_plane(20.0, 75.0)
    np.testing.assert_allclose(
        sgd_brdf(wi, wo, SGD_OBSIDIAN), np.array(SGD_OBSIDIAN["rhoD"]) / np.pi
    )
    wi, wo, *_ = in_plane(20.0, 60.0)
    assert np.all(sgd_brdf(wi, wo, SGD_OBSIDIAN) >= np.array(SGD_OBSIDIAN["rhoD"]) / np.pi)


def test_below_the_horizon_is_zero_and_shapes_broadcast():
    wi = np.array([[0.0, 0.0, 1.0], [0.6, 0.0, -0.8]])
    wo = np.array([0.0, 0.6, 0.8])
    for rho in (abc_brdf(wi, wo, **ABC), sgd_brdf(wi, wo, SGD_ALUM_BRONZE)):
        assert rho.shape == (2, 3)
        assert np.all(rho[0] > 0) and np.all(rho[1] == 0)


def test_unpolarized_fresnel_limits():
    # normal incidence: ((n - 1)/(n + 1))^2; grazing: 1
    assert unpolarized_fresnel(1.0, 1.5) == pytest.approx(0.04, rel=1e-12)
    assert unpolarized_fresnel(1e-9, 1.5) == pytest.approx(1.0, abs=1e-6)


def test_tables_hold_every_material_with_the_printed_values(data_dir):
    abc, sgd = read_abc_table(), read_sgd_table()
    assert len(abc) == 100 and len(sgd) == 100 and set(abc) == set(sgd)
    fit = abc["alum-bronze"]
    assert isinstance(fit, ABCFit) and isinstance(sgd["alum-bronze"], SGDFit)
    np.testing.assert_array_equal(fit.kd, ABC["kd"])
    assert (fit.b, fit.c, fit.ior) == (ABC["b"], ABC["c"], ABC["ior"])
    for name, values in SGD_OBSIDIAN.items():
        np.testing.assert_array_equal(sgd["black-obsidian"].params[name], values)
    wi, wo, *_ = in_plane(30.0, 45.0)
    np.testing.assert_allclose(fit.evaluate(wi, wo), abc_brdf(wi, wo, **ABC), rtol=1e-15)


def test_bad_tables_are_one_line_errors(tmp_path):
    bad = tmp_path / "abc.csv"
    bad.write_text("name,kD_r,kD_g\nx,1,2\n")
    with pytest.raises(BadInput, match="column 'kD_b' missing"):
        read_abc_table(bad)
    bad.write_text("name,kD_r,kD_g,kD_b,A_r,A_g,A_b,B,C,ior\nx,1,2,3,4,5,6,7,8,nan\n")
    with pytest.raises(BadInput, match="line 2: ior = nan is not finite"):
        read_abc_table(bad)
    with pytest.raises(BadInput, match="does not exist"):
        read_sgd_table(tmp_path / "none.csv")


@pytest.mark.parametrize("material", ["teflon", "gold-paint"])
def test_scale_agrees_with_the_reconstruction(data_dir, material):
    """Orders of magnitude: the published fits, as normalised, match the reconstruction.

    On two materials both fits reproduce the neural reconstruction with a mean log ratio near
    0 and a log-RMSE below 0.4 (θi, θo < 80°, every 9th φd bin); ABC's specular term scaled by
    π or 1/π (the normalisations of other papers) is clearly worse.
    """
    from bayesbrdf.bench.fits import direction_grid
    from bayesbrdf.io.nbrdf import read_nbrdf

    flat, _, wi, wo = direction_grid(phi_step=9)
    table = read_nbrdf(material)
    src, mask = table.values.reshape(-1, 3)[flat], table.mask.reshape(-1, 3)[flat]
    abc, sgd = read_abc_table()[material], read_sgd_table()[material]

    def stats(rho):
        r = (np.log(rho + 1e-3) - np.log(src + 1e-3))[mask]
        return float(np.mean(r)), float(np.sqrt(np.mean(r**2)))

    for fit in (abc, sgd):
        bias, rmse = stats(fit.evaluate(wi, wo))
        assert abs(bias) < 0.15 and rmse < 0.4, (fit.label, bias, rmse)
    _, rmse = stats(abc.evaluate(wi, wo))
    for scale in (np.pi, 1 / np.pi):
        other = abc_brdf(wi, wo, abc.kd, abc.a * scale, abc.b, abc.c, abc.ior)
        assert stats(other)[1] > rmse + 0.1
